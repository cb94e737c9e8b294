"""``adl-slew faults``: run the fault matrix (every defined fault) through the node graph.

Each fault is one ``adl-slew bringup`` of the ADL controller (in this process, through
:func:`adl_slew.graph.bringup.run_bringup` and its hooks) with fault parameters in an extra
parameter file, or with a node killed at a chosen moment, or one bad-input command line run
as its own process. Every run is judged from its recording (MCAP; recovered first when the
recorder was killed) and the command's exit status, never from the nodes' logs:

- detected: the flag or counter that shows the fault in ``controller/status`` or in a node's
  ``diagnostics`` (both recorded), or for bad input a non-zero exit with a message that names
  the parameter, and no node process left;
- reaction time: fault specific (fallback: t2 - t*; recorder: recorded data lost before the
  kill);
- max root moment / allowable over the maneuver (true moment, ground truth), and the
  no-fault figure of the same mode for comparison;
- controller killed: the driver goes on with the last plan, which is complete: the torque
  after the plan's end (zero) and the hub angle at the end against theta_f;
- messages recorded vs expected in the maneuver (one per sample on the 1 kHz streams), and
  what the nodes report as published/injected.

``--json`` prints one JSON object per line; ``--only NAME`` runs some faults (``--list``
lists them).
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from adl_slew.graph.bringup import BringupHooks

#: A slew the last plan finished ends within this of theta_f [rad] (3 deg).
FINISHED_ANGLE_RAD = 0.05
#: Recorded data a killed recorder may lose [s].
RECORDER_LOSS_GOAL_S = 0.2


class _Stop(Exception):
    """Ends a bringup from a hook, after a fault that stops the maneuver."""


@dataclass
class Fault:
    """One row of the matrix.

    Attributes
    ----------
    name : str
        Row name (``--only``).
    what : str
        The fault, in words.
    mode : str
        ``lockstep`` or ``realtime``.
    params : dict
        ``{node: {parameter: value}}`` for an extra parameter file.
    kill : tuple or None
        (node, phase or None for at readiness, seconds to run on after the kill or None to
        let the maneuver finish). With the controller killed, the run stops earlier, once
        the driver has ended its arming (the last plan executed to its end, or a stop, trip
        or expiry) and the recorder holds :data:`SAMPLES_AFTER_END` ground-truth samples past
        it: a final state, whatever the load; the seconds are then only a safety bound.
    argv : list or None
        A bad-input ``adl-slew bringup`` command line instead of a run.
    expect : str
        For bad input: a text the error message must contain.
    """

    name: str
    what: str
    mode: str = 'lockstep'
    params: dict = field(default_factory=dict)
    kill: tuple | None = None
    argv: list | None = None
    expect: str = ''
    no_disk: bool = False


#: Ground-truth samples the recorder must hold past the driver's end of the arming before a
#: killed-controller run stops (the evaluation reads the last 100 of them).
SAMPLES_AFTER_END = 300

_SENSOR_LOSS = {'plant_sim': {'fault_drop_ratio': 0.05, 'fault_seed': 11},
                'sensor_publisher': {'fault_drop_ratio': 0.05, 'fault_seed': 12}}
_BAD_VALUES = {'plant_sim': {'fault_nan_ratio': 0.01, 'fault_spike_ratio': 0.01,
                             'fault_seed': 21},
               'sensor_publisher': {'fault_nan_ratio': 0.005, 'fault_spike_ratio': 0.005,
                                    'fault_seed': 22}}

FAULTS = (
    Fault('baseline_lockstep', 'no fault (lockstep)'),
    Fault('baseline_realtime', 'no fault (real time)', 'realtime'),
    Fault('estimator_dead', '1. estimator killed before the maneuver (real time)', 'realtime',
          kill=('etfe_estimator', None, None)),
    Fault('estimator_dead_lockstep', '1. estimator killed before the maneuver (lockstep, '
          'estimate_timeout_s 2 s)', params={'adl_controller': {'estimate_timeout_s': 2.0}},
          kill=('etfe_estimator', None, None)),
    Fault('estimate_late', '2. estimate 60 ms after t* (t2 is due ~30 ms after t*; lockstep)',
          params={'adl_controller': {'controller': {'estimate_latency_s': 0.06}}}),
    Fault('estimate_late_realtime', '2. estimator publishes 50 ms late (real time)',
          'realtime', params={'etfe_estimator': {'fault_publish_delay_s': 0.05}}),
    Fault('controller_dead', '3. controller killed in the hold phase (real time)', 'realtime',
          kill=('adl_controller', 'hold', 60.0)),
    Fault('sensor_loss', '4. 5 % loss on daq/raw and 5 % on sensors/joint_states (real time)',
          'realtime', params=_SENSOR_LOSS),
    Fault('bad_values', '5. NaN and spikes: 1 % each on daq/raw, 0.5 % each on '
          'sensors/joint_states (lockstep)', params=_BAD_VALUES),
    Fault('frozen_gauge', '5. gauge frozen for 0.3 s from 1 s (lockstep)',
          params={'plant_sim': {'fault_freeze_start_s': 1.0, 'fault_freeze_duration_s': 0.3}}),
    Fault('recorder_killed', '7. recorder killed in the hold phase (real time)', 'realtime',
          kill=('recorder', 'hold', 1.0)),
    Fault('bad_stiffness', '6. negative stiffness', argv=['--params-file', '{plant_neg}'],
          expect='plant.flexural_rigidity_n_m2'),
    Fault('bad_dl', '6. DL outside the feasible band (traditional DL)',
          argv=['--params-file', '{dl_high}'], expect='controller.dl_ratio'),
    Fault('bad_trigger', '6. trigger fraction that leaves no feasible DL for ADL (node check)',
          argv=['--params-file', '{trigger_low}'], expect='controller.trigger_fraction'),
    Fault('bad_rates', '6. sensor_publisher at 500 Hz, the rest at 1 kHz',
          argv=['--params-file', '{rate_500}'], expect='sample_rate_hz'),
    Fault('bad_controller', '6. unknown controller name', argv=['--controller', 'pid'],
          expect='--controller'),
    Fault('bad_estimator', '6. unknown estimator name', argv=['--params-file', '{est_bad}'],
          expect='estimator.name'),
    Fault('missing_config', '6. missing config file', argv=['--config', '/nonexistent.yaml'],
          expect='/nonexistent.yaml'),
    Fault('output_unwritable', '8. recording into a directory that cannot be written',
          argv=['--record', '/proc/adl_slew_fault.mcap'], expect='--record'),
    Fault('disk_full', '8. not enough free space for the recording (more asked than free)',
          argv=[], expect='bytes free', no_disk=True),
)

_BAD_FILES = {
    'plant_neg': {'/**': {'ros__parameters': {'plant': {'flexural_rigidity_n_m2': -0.175}}}},
    'dl_high': {'/**': {'ros__parameters': {'controller': {'dl_ratio': 0.7}}}},
    'trigger_low': {'/**/adl_controller': {'ros__parameters': {
        'controller': {'trigger_fraction': 0.1}}}},
    'rate_500': {'/**/sensor_publisher': {'ros__parameters': {
        'maneuver': {'sample_rate_hz': 500.0}}}},
    'est_bad': {'/**': {'ros__parameters': {'estimator': {'name': 'kalman'}}}},
}


# ----------------------------------------------------------------------------- one run
class _Hooks(BringupHooks):
    """Bringup hooks that kill a node at readiness or in a phase, then maybe stop."""

    def __init__(self, fault: Fault):
        self.summary = None
        self.fault = fault
        self.killed_ns = None
        self.killed_monotonic = None

    def on_ready(self, processes, monitor) -> None:
        if self.fault.kill and self.fault.kill[1] is None:
            self._kill(processes)

    def on_spin(self, processes, monitor) -> None:
        kill = self.fault.kill
        if kill and kill[1] is not None and self.killed_ns is None \
                and monitor.status.get('phase') == kill[1]:
            self._kill(processes)
        if kill and kill[2] is not None and self.killed_monotonic is not None and (
                time.monotonic() > self.killed_monotonic + kill[2]
                or (kill[0] == 'adl_controller' and _driver_done_and_recorded(monitor))):
            raise _Stop()

    def may_exit(self, name: str) -> bool:
        return bool(self.fault.kill) and name == self.fault.kill[0]

    def on_summary(self, summary) -> None:
        self.summary = summary

    def _kill(self, processes) -> None:
        for proc in processes:
            if proc.name == self.fault.kill[0]:
                proc.signal_group(signal.SIGKILL)
        self.killed_ns = time.time_ns()
        self.killed_monotonic = time.monotonic()


def _driver_done_and_recorded(monitor) -> bool:
    """Whether the driver has ended its arming and the recorder holds
    :data:`SAMPLES_AFTER_END` ground-truth samples past that end (counts, not times)."""
    plant = monitor.diagnostics.get('plant_sim', {})
    end = plant.get('arming_ended_sample')
    recorded = monitor.diagnostics.get('recorder', {}).get('count ground_truth/joint_states')
    # The recorder counts from its own start, never before the driver's first sample, so
    # its count reaching the driver's sample index means it has recorded at least that far.
    return end is not None and recorded is not None and recorded >= end + SAMPLES_AFTER_END


def _params_file(fault: Fault, folder: Path) -> list:
    if not fault.params:
        return []
    path = folder / f'{fault.name}.yaml'
    path.write_text(yaml.safe_dump({f'/**/{node}': {'ros__parameters': values}
                                    for node, values in fault.params.items()}))
    return ['--params-file', str(path)]


def run_fault(fault: Fault, folder: Path, seed: int = 0) -> dict:
    """Run one fault; its row of the table (see the module docstring)."""
    if fault.argv is not None:
        return _bad_input(fault, folder)
    from adl_slew.graph import bringup

    record = folder / f'{fault.name}.mcap'
    # --overwrite: a kept folder (--keep) is run again over its old recordings.
    argv = ['--controller', 'adl', '--mode', fault.mode, '--seed', str(seed), '--record',
            str(record), '--overwrite', '--json'] + _params_file(fault, folder)
    args = bringup.build_parser().parse_args(argv)
    hooks = _Hooks(fault)
    out = open(os.devnull, 'w')
    error = None
    t0 = time.monotonic()
    try:
        bringup.run_bringup(args, out, hooks)
    except _Stop:
        pass
    except Exception as exc:  # noqa: BLE001 - reported in the row
        error = f'{type(exc).__name__}: {exc}'
    finally:
        out.close()
    row = {'fault': fault.name, 'what': fault.what, 'mode': fault.mode,
           'wall_time_s': round(time.monotonic() - t0, 1)}
    if error and not record.exists():
        row.update(detected=False, error=error)
        return row
    row.update(evaluate(fault, record, hooks.killed_ns))
    row['killed_ns'] = hooks.killed_ns
    if error:
        row['bringup_error'] = error.splitlines()[0]
    return row


def _leftover_nodes(domain_id: str) -> list:
    from adl_slew.graph.bringup import node_pids

    return node_pids(domain_id)


def _bad_input(fault: Fault, folder: Path) -> dict:
    files = {}
    for key, document in _BAD_FILES.items():
        files[key] = folder / f'{key}.yaml'
        files[key].write_text(yaml.safe_dump(document))
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in fault.argv]
    if '--controller' not in argv:
        argv = ['--controller', 'adl'] + argv
    t0 = time.monotonic()
    if fault.no_disk:
        argv = _no_disk_argv(argv, folder)
    done = subprocess.run([sys.executable, '-m', 'adl_slew.graph.bringup'] + argv,
                          capture_output=True, text=True, timeout=300)
    code, message = done.returncode, done.stderr
    wall = time.monotonic() - t0
    left = _leftover_nodes(os.environ.get('ROS_DOMAIN_ID', ''))
    lines = [ln for ln in message.splitlines() if 'error' in ln.lower() or fault.expect in ln]
    named = fault.expect in message
    return {'fault': fault.name, 'what': fault.what, 'mode': 'bad input',
            'detected': code != 0 and named and not left, 'exit_code': code,
            'message': (lines[0] if lines else message.strip()[:200])[:300],
            'processes_left': len(left), 'reaction_time_s': round(wall, 2),
            'wall_time_s': round(wall, 1)}


def _no_disk_argv(argv: list, folder: Path) -> list:
    """``adl-slew bringup`` asking for more free space than the file system has (disk full)."""
    import shutil

    free_mb = shutil.disk_usage(folder).free / 2 ** 20
    return argv + ['--record', str(folder / 'full.mcap'), '--overwrite', '--min-free-mb',
                   f'{free_mb + 1024:.0f}']


# ----------------------------------------------------------------------------- judging
def _diagnostics(path) -> dict:
    """The last ``diagnostics`` values of each node in a recording."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    out: dict = {}
    with open(path, 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, _, msg in reader.iter_decoded_messages(topics=['/diagnostics']):
            for status in msg.status:
                out.setdefault(status.name.rsplit('/', 1)[-1], {}).update(
                    {kv.key: json.loads(kv.value) for kv in status.values})
    return out


def _readable(record: Path) -> tuple:
    """(path to read, messages recovered or None) — recovers a file without footer."""
    from adl_slew.recording.mcap_files import read_recording, recover_file

    try:
        read_recording(record)
        return record, None
    except Exception:  # noqa: BLE001 - a torn file: recover it
        repaired = record.with_name(record.stem + '.recovered.mcap')
        return repaired, recover_file(record, repaired, overwrite=True).messages


def evaluate(fault: Fault, record: Path, killed_ns: int | None) -> dict:
    """The row of one run from its recording (see the module docstring)."""
    from adl_slew.core.params import load_config
    from adl_slew.recording.mcap_files import read_recording

    cfg = load_config()
    path, recovered = _readable(record)
    rec = read_recording(path)
    diag = _diagnostics(path)
    statuses = [s for s in rec.status if s.get('maneuver_start_ns') is not None]
    last = statuses[-1] if statuses else {}
    flags = list(last.get('flags') or [])
    rate = cfg.maneuver.sample_rate_hz
    start = last.get('maneuver_start_ns')
    truth = rec.ground_truth
    n = last.get('samples')
    index = (np.round((truth['stamp_ns'] - start) * rate / 1e9).astype(np.int64)
             if start is not None else np.zeros(0, dtype=np.int64))
    end = n if n is not None else (int(index.max()) + 1 if index.size else 0)
    keep = (index >= 0) & (index < end)
    allowable = cfg.controller.allowable_root_moment_n_m
    moment = truth['root_moment_n_m'][keep]
    row = {'flags': flags, 'state': last.get('state'), 'reason': last.get('reason'),
           'samples': int(end),
           'max_root_moment_ratio': (round(float(np.abs(moment).max()) / allowable, 4)
                                     if moment.size else None),
           'inputs': last.get('inputs')}
    row['recorded'] = {topic: int(np.count_nonzero(
        (np.round((part['stamp_ns'] - (start or 0)) * rate / 1e9) >= 0)
        & (np.round((part['stamp_ns'] - (start or 0)) * rate / 1e9) < end)))
        for topic, part in (('ground_truth', truth), ('measurement', rec.measurement),
                            ('command', rec.command), ('daq', rec.daq))}
    sensors = diag.get('sensor_publisher', {})
    plant = diag.get('plant_sim', {})
    row['reported'] = {'plant_injected': plant.get('injected'),
                       'plan': plant.get('plan'),
                       'sensor_rejected': {k: v for k, v in sensors.items()
                                           if k.startswith('rejected ')},
                       'sensor_input_missing': sensors.get('input missing'),
                       'sensor_frozen': sensors.get('frozen'),
                       'sensor_injected': sensors.get('injected'),
                       'estimator': {k: v for k, v in diag.get('etfe_estimator', {}).items()
                                     if k.startswith(('input ', 'rejected ', 'filled'))}}
    row['finite_commands'] = bool(np.all(np.isfinite(rec.command['torque_n_m'])))
    row.update(_judge(fault, row, rec, last, start, killed_ns, recovered, rate,
                      cfg.maneuver.slew_angle_rad))
    return row


def _judge(fault, row, rec, last, start, killed_ns, recovered, rate,
           slew_angle_rad: float) -> dict:
    """detected, reaction time and the fault-specific figures."""
    flags = row['flags']
    t_star = last.get('t_star_s')
    switches = last.get('switch_times_s') or []
    t2 = switches[1] if len(switches) > 1 else None
    inputs = row['inputs'] or {}
    out: dict = {'reaction_time_s': None, 'torque_after_fault_n_m': None}
    name = fault.name
    if name.startswith('baseline'):
        out['detected'] = None
        out['plan'] = row['reported']['plan']
    elif name.startswith('estimator_dead'):
        out['detected'] = 'fallback_model' in flags
        if t_star is not None and t2 is not None:
            out['reaction_time_s'] = round(t2 - t_star, 4)  # fallback committed at t2
        out['fallback_late'] = 'estimate_late' in flags
    elif name.startswith('estimate_late'):
        out['detected'] = bool({'estimate_late', 'estimate_after_commit'} & set(flags))
        if t_star is not None and t2 is not None:
            out['reaction_time_s'] = round(t2 - t_star, 4)
    elif name == 'controller_dead':
        out.update(_finished_by_plan(rec, killed_ns, slew_angle_rad))
    elif name == 'sensor_loss':
        out['detected'] = bool(inputs.get('missing')) and 'measurements_missing' in flags
        out['t_star_s'] = t_star
        out['switch_times_s'] = switches[:4]
        out['omega_1_rad_s'] = last.get('omega_1_rad_s')
    elif name == 'bad_values':
        rejected = row['reported']['sensor_rejected']
        out['detected'] = (sum(rejected.values()) > 0 and 'measurements_rejected' in flags
                           and row['finite_commands'])
    elif name == 'frozen_gauge':
        frozen = row['reported']['sensor_frozen'] or {}
        out['detected'] = bool(frozen.get('events'))
    elif name == 'recorder_killed':
        out.update(_recorder_loss(rec, killed_ns, recovered))
    return out


def _finished_by_plan(rec, killed_ns, slew_angle_rad: float) -> dict:
    """After the controller's death: the torque at the end of the record and how close the
    hub came to rest at theta_f under the last plan (real-time stamps are wall-clock times,
    compared with the time of the kill)."""
    truth = rec.ground_truth
    if killed_ns is None or truth['stamp_ns'].size == 0:
        return {'detected': False}
    after = truth['stamp_ns'] >= killed_ns
    applied = truth['torque_n_m']
    last = applied[-100:]
    error = float(truth['hub_angle_rad'][-1] - slew_angle_rad)
    before = applied[~after]
    return {'detected': bool(after.any()) and not last.any()
            and abs(error) <= FINISHED_ANGLE_RAD,
            'torque_after_fault_n_m': float(np.abs(last).max()) if last.size else None,
            'final_angle_error_rad': round(error, 5),
            'torque_at_kill_n_m': float(before[-1]) if before.size else None}


def _recorder_loss(rec, killed_ns, recovered) -> dict:
    """Data lost by the killed recorder: the kill time less the last recovered sample."""
    truth = rec.ground_truth['stamp_ns']
    if killed_ns is None or truth.size == 0:
        return {'detected': False}
    before = truth[truth <= killed_ns]
    lost = (killed_ns - int(before.max())) / 1e9 if before.size else None
    return {'detected': recovered is not None, 'recovered_messages': recovered,
            'reaction_time_s': None if lost is None else round(lost, 4),
            'recorded_loss_s': None if lost is None else round(lost, 4)}


# ----------------------------------------------------------------------------- table
def _baseline_for(rows: list, mode: str) -> float | None:
    for row in rows:
        if row['fault'] == f'baseline_{mode}':
            return row.get('max_root_moment_ratio')
    return None


def _print_table(rows: list, out) -> None:
    cols = ('fault', 'mode', 'detected', 'reaction_time_s', 'max_root_moment_ratio',
            'baseline_ratio', 'torque_after_fault_n_m', 'recorded', 'flags')
    print(' | '.join(cols), file=out)
    for row in rows:
        cells = []
        for c in cols:
            v = row.get(c)
            if c == 'recorded' and isinstance(v, dict):
                v = f"{v['ground_truth']}/{v['command']}/{v['measurement']} of {row['samples']}"
            elif c == 'flags':
                v = ','.join(v or []) or (row.get('message') or '')[:90]
            cells.append(str(v))
        print(' | '.join(cells), file=out)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='adl-slew faults', description=__doc__.splitlines()[0])
    parser.add_argument('--json', action='store_true', help='one JSON object per fault')
    parser.add_argument('--only', nargs='+', metavar='NAME', help='run only these faults')
    parser.add_argument('--list', action='store_true', help='list the faults and exit')
    parser.add_argument('--keep', metavar='DIR', help='keep the recordings here')
    parser.add_argument('--seed', type=int, default=0, help='sensor noise seed')
    return parser


def main(argv=None) -> int:
    """Entry point of ``adl-slew faults``; 0 if every fault was detected, 1 if not."""
    args = build_parser().parse_args(argv)
    names = [f.name for f in FAULTS]
    if args.list:
        for f in FAULTS:
            print(f'{f.name:26s} {f.what}')
        return 0
    for name in args.only or ():
        if name not in names:
            print(f'adl-slew faults: error: --only {name!r} is not a fault; choose from '
                  f'{names}', file=sys.stderr)
            return 2
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    folder = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix='adl_faults_'))
    folder.mkdir(parents=True, exist_ok=True)
    rows = []
    for fault in FAULTS:
        if args.only and fault.name not in args.only:
            continue
        row = run_fault(fault, folder, args.seed)
        row['baseline_ratio'] = _baseline_for(rows, fault.mode)
        rows.append(row)
        if args.json:
            print(json.dumps(row), flush=True)
    if not args.json:
        _print_table(rows, sys.stdout)
    return 0 if all(r.get('detected') is not False for r in rows) else 1


if __name__ == '__main__':
    sys.exit(main())
