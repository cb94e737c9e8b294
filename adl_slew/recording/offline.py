"""Offline bags and offline estimation: recorded runs without a running graph or rclpy.

Two directions, both with ``mcap`` / ``mcap_ros2`` and numpy only (rclpy is never imported):

:func:`write_offline_bag`
    A core :class:`~adl_slew.core.simulate.SimulationResult` as an MCAP file with the topics,
    types, QoS metadata, field mapping and stamps the graph's ``recorder`` writes
    (``docs/topic_contract.md``), serialized to CDR by ``mcap_ros2`` from the schema text, and
    with the ``adl_slew.run`` metadata record (mode ``offline``). So ``compare``, ``estimate``,
    rosbags, Foxglove and ``ros2 bag`` treat an offline run like a recorded graph run.
    What an offline run does not hold is made the way the graph makes it: the estimates (and
    ETFE spectra) are computed on the windows the ``etfe_estimator`` node uses
    (:func:`run_estimates`, which reproduces the simulation's estimates exactly), the true hub
    rate by propagating the plant under the recorded torque, the encoder counts from the
    measured angle (an exact integer multiple of the count).
:func:`estimate_recording` (``adl-slew estimate FILE.mcap``)
    Re-runs any core estimator on a recorded run with the live windows: the maneuver starts at
    the first non-zero torque command, t* is found by the core ``TStarDetector`` on the
    measured root moment, and the windows end at ``estimation_window_ends`` (the node's code
    path). Each result is shown beside the live estimate recorded in the bag.

Offline bags are stamped from ``OFFLINE_START_NS`` (sample k at ``k / sample_rate_hz``), and
every message is logged at its stamp.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from adl_slew import command, contract
from adl_slew.core.estimators import ESTIMATORS
from adl_slew.core.maneuver import run_estimates
from adl_slew.core.params import TestbedConfig, check_choice, load_config
from adl_slew.core.plan import TorquePlan
from adl_slew.core.plant import Plant, modal_model
from adl_slew.core.simulate import SimulationResult
from adl_slew.recording.mcap_files import (RUN_METADATA_NAME, McapRecordingWriter, RunInfo,
                                           check_mcap_file, message_definition, qos_metadata,
                                           read_recording, read_run_info, run_metadata, type_hash)

#: Stamp of sample 0 of an offline bag [ns].
OFFLINE_START_NS = 0


# ----------------------------------------------------------------------------- writing
def _true_rate(result: SimulationResult, dt_s: float) -> np.ndarray:
    """The plant's hub rate under the run's torque (the simulation does not keep it)."""
    plant = Plant(result.plant, dt_s)
    torque = result.torque_n_m
    rate = np.empty(torque.size)
    edges = np.concatenate([[0], np.flatnonzero(np.diff(torque)) + 1, [torque.size]])
    for a, b in zip(edges[:-1], edges[1:]):
        states = plant.trajectory(float(torque[a]), int(b - a))
        rate[a:b] = plant.outputs(states[:, :-1]).hub_rate_rad_s
        plant.state = states[:, -1].copy()
    return rate


#: The arming id of an offline recording's plan (no driver issued one).
OFFLINE_ARMING = 'offline'


def write_offline_bag(path, result: SimulationResult, cfg: TestbedConfig,
                      label: str | None = None,
                      source: str = 'adl_slew.recording.offline') -> Path:
    """Write a simulated run as an MCAP file laid out as the graph's recording.

    Parameters
    ----------
    path : path-like
        Output ``.mcap`` (overwritten).
    result : SimulationResult
        From :func:`adl_slew.core.simulate.simulate`.
    cfg : TestbedConfig
        The configuration the run was simulated with (``result.plant`` is the plant); stored
        in the run metadata with the estimator the run used.
    label : str or None
        Name of the run in comparisons (e.g. ``adl_paper``), stored as ``label`` in the run
        metadata; default the controller's name.
    source : str
        What made the file (run metadata ``source``).

    Returns
    -------
    Path
        The file written.
    """
    path = Path(path)
    rate_hz = cfg.maneuver.sample_rate_hz
    dt = cfg.maneuver.dt_s
    is_adl = result.controller == 'adl'
    est_name = result.estimator if is_adl and result.estimator else cfg.estimator.name
    cfg_run = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator,
                                                                     name=est_name))
    start = OFFLINE_START_NS
    n = result.t_s.size
    stamps = [contract.sample_time_ns(start, k, rate_hz) for k in range(n)]
    records = []  # (log time, order, topic, CDR bytes)

    def put(topic: contract.Topic, stamp_ns: int, data: bytes, order: int) -> None:
        records.append((stamp_ns, order, topic.resolved(), data))

    def diagnostics(topic: contract.Topic, stamp_ns: int, name: str, values: dict,
                    level: int = contract.LEVEL_OK, message: str = '', order: int = 0):
        put(topic, stamp_ns, contract.diagnostic_array_cdr(stamp_ns, name, values, level,
                                                           message), order)

    meas = result.measured
    counts_per_rad = cfg.sensors.encoder_counts_per_rev / (2.0 * math.pi)
    counts = np.rint(meas.hub_angle_rad * counts_per_rad)
    true_rate = _true_rate(result, dt)
    limit = result.plant.max_torque_n_m
    applied = np.clip(result.torque_n_m, -limit, limit)
    for k in range(n):
        stamp = stamps[k]
        put(contract.DAQ_RAW, stamp, contract.daq_raw_cdr(
            stamp, int(counts[k]), float(meas.gauge_v[k]), float(applied[k])), 1)
        put(contract.GROUND_TRUTH, stamp, contract.joint_state_values_cdr(
            stamp, float(result.hub_angle_rad[k]), float(true_rate[k]),
            float(result.root_moment_n_m[k]), float(applied[k])), 2)
        put(contract.MEASUREMENT, stamp, contract.joint_state_values_cdr(
            stamp, float(meas.hub_angle_rad[k]), float(meas.hub_rate_rad_s[k]),
            float(meas.root_moment_n_m[k]), float(applied[k])), 3)
    # The run's whole torque as one complete plan (offline, nothing revised it late).
    plan = TorquePlan.from_runs(0, [(float(t), 1) for t in result.torque_n_m])
    put(contract.TORQUE_PLAN, start, contract.plan_cdr(start, plan, rate_hz, OFFLINE_ARMING),
        0)
    # The driver's arming as the graph's driver reports it: executing from the start, the
    # plan run out at its end.
    counts = {'armings': 1, 'arm_refused': 0, 'completed': 0, 'stopped': 0, 'expired': 0,
              'limit_trips': 0, 'not_armed': 0, 'foreign': 0}
    diagnostics(contract.DRIVER_STATE, start, 'driver/state',
                {'state': 'executing', 'arming_id': OFFLINE_ARMING, 'ended': None,
                 'hard_limit': None, 'driver': counts}, message='executing', order=0)
    diagnostics(contract.DRIVER_STATE, contract.sample_time_ns(start, plan.end(), rate_hz),
                'driver/state', {'state': 'idle', 'arming_id': OFFLINE_ARMING,
                                 'ended': 'completed', 'hard_limit': None,
                                 'driver': dict(counts, completed=1)},
                message='idle (last arming: completed)', order=0)
    applied_estimates = []
    if is_adl:
        k_star, windows = run_estimates(cfg_run, est_name, result.torque_n_m,
                                        meas.root_moment_n_m)
        for w in windows:
            stamp = contract.sample_time_ns(start, w.n_samples - 1, rate_hz)
            values, details = contract.estimate_message(start, w, k_star, cfg_run)
            if w.estimate is None:
                diagnostics(contract.ESTIMATE, stamp, 'estimate', values, contract.LEVEL_ERROR,
                            w.error, 4)
                continue
            applied_estimates.append(w.estimate.omega_1_rad_s)
            diagnostics(contract.ESTIMATE, stamp, 'estimate', values, contract.LEVEL_OK,
                        f'{w.window}: omega_1 = {w.estimate.omega_1_rad_s:.4f} rad/s', 4)
            diagnostics(contract.ESTIMATE_DIAGNOSTICS, stamp, 'estimate/diagnostics', details,
                        contract.LEVEL_OK, w.window, 5)
    status = dataclasses.asdict(result.status)
    values = {'state': 'done', 'controller': result.controller,
              'estimator': est_name if is_adl else None, 'maneuver_start_ns': start,
              'samples': n}
    values.update(status)
    values['estimates_applied_omega_1_rad_s'] = applied_estimates
    end = contract.sample_time_ns(start, n, rate_hz)
    diagnostics(contract.STATUS, end, 'controller/status', values,
                contract.LEVEL_WARN if status['flags'] else contract.LEVEL_OK,
                f'done, phase {status["phase"]}', 6)
    diagnostics(contract.DIAGNOSTICS, start, 'simulate', {'mode': 'offline', 'source': source},
                order=7)
    records.sort(key=lambda r: (r[0], r[1]))

    writer = McapRecordingWriter(path)
    try:
        metadata = run_metadata(cfg_run, result.plant, result.controller,
                                est_name if is_adl else None, result.seed, 'offline', source)
        metadata['label'] = label or result.controller
        writer.add_metadata(RUN_METADATA_NAME, metadata)
        for entry in contract.RECORDED:
            qos = entry.qos_profile
            hashed = type_hash(entry.type_name)
            writer.add_raw_channel(entry.resolved(), entry.type_name,
                                   message_definition(entry.type_name).encode(),
                                   dict({'offered_qos_profiles': qos_metadata(
                                       qos.reliable, qos.transient_local, qos.depth)},
                                       **({'topic_type_hash': hashed} if hashed else {})))
        for stamp, _, topic, data in records:
            writer.write(topic, data, stamp, stamp)
    finally:
        writer.close()
    return path


# ----------------------------------------------------------------------------- reading
@dataclass(frozen=True)
class RecordedManeuver:
    """The estimator's inputs of one recorded maneuver (see :func:`recorded_maneuver`)."""

    start_ns: int
    torque_n_m: np.ndarray
    moment_n_m: np.ndarray
    live: list


def recorded_maneuver(rec, cfg: TestbedConfig) -> RecordedManeuver:
    """Torque and measured moment of the last maneuver of a recording, as the node buffers them.

    The maneuver is the one of the last ``done`` controller status (the first one in the
    file if none is done, e.g. a recovered bag); as in ``etfe_estimator`` it starts at the
    first non-zero torque command from then on, the torque of a missing command is the last
    one held, and the measured moment runs over the consecutive samples from the start.

    Raises
    ------
    ValueError
        If the recording holds no non-zero torque command or no measurement from its start.
    """
    cmd, meas = rec.command, rec.measurement
    done = [s for s in rec.status if s.get('state') == 'done']
    after = int(done[-1]['maneuver_start_ns']) if done else None
    stamps = cmd.get('stamp_ns', np.zeros(0, dtype=np.int64))
    torque = cmd.get('torque_n_m', np.zeros(0))
    moving = (torque != 0.0) & (stamps >= after if after is not None else True)
    if not np.any(moving):
        raise ValueError('the recording holds no non-zero torque command (no maneuver)')
    first = int(np.flatnonzero(moving)[0])
    start = int(stamps[first])
    rate = cfg.maneuver.sample_rate_hz
    k = np.round((stamps[first:] - start) * rate / contract.NS_PER_S).astype(np.int64)
    keep = np.concatenate([[True], np.diff(k) > 0])  # repeated commands: the first counts
    k, values = k[keep], torque[first:][keep]
    held = values[np.searchsorted(k, np.arange(k[-1] + 1), side='right') - 1]
    km = np.round((meas['stamp_ns'] - start) * rate / contract.NS_PER_S).astype(np.int64)
    km_keep = km >= 0
    km, moment = km[km_keep], meas['root_moment_n_m'][km_keep]
    _, first_of = np.unique(km, return_index=True)
    km, moment = km[first_of], moment[first_of]
    gaps = np.flatnonzero(km != np.arange(km.size))
    length = int(gaps[0]) if gaps.size else int(km.size)
    if length == 0:
        raise ValueError(f'the recording has no measurement at the maneuver start '
                         f'({start / 1e9:.6f} s)')
    live = [e for e in rec.estimates if e.get('maneuver_start_ns') == start]
    return RecordedManeuver(start, held, moment[:length], live)


def run_config(path, config: str | None = None) -> tuple:
    """(RunInfo or None, TestbedConfig, plant) of a recording.

    The run metadata gives the configuration and the plant; ``config`` (a YAML file) is used
    instead when given, and the package's default configuration when the file has no run
    metadata (the plant is then taken to be the model).
    """
    info = read_run_info(path)
    if config is not None:
        cfg = load_config(config)
        return info, cfg, info.plant if info is not None else cfg.plant
    if info is None:
        cfg = load_config()
        return None, cfg, cfg.plant
    return info, info.config, info.plant


def estimate_recording(path, estimator: str | None = None, config: str | None = None) -> dict:
    """Re-run an estimator on a recorded run with the live windows (see the module docstring).

    Parameters
    ----------
    path : path-like
        The ``.mcap`` file.
    estimator : str or None
        A key of ``ESTIMATORS``; default the one the run used.
    config : str or None
        A configuration YAML to use instead of the one recorded in the file.

    Returns
    -------
    dict
        JSON-ready: ``file``, ``estimator``, ``maneuver_start_ns``, ``k_star``, ``t_star_s``,
        ``omega_1_true_rad_s`` and ``omega_2_true_rad_s`` (of the recorded plant),
        ``run`` (the run metadata or None) and ``windows``: per window ``window``,
        ``n_samples``, ``omega_1_rad_s``, ``omega_2_rad_s``, ``static_gain_n_m_per_n_m``,
        ``omega_1_error_ratio`` (vs the true plant), ``error``, ``compute_time_s``, the
        recorded ``live`` estimate of that window (or None) and ``equal_to_live`` (True when
        the same estimator gives bit-identical omega_1 and omega_2).
    """
    path = check_mcap_file(path, 'FILE')
    rec = read_recording(path)
    info, cfg, plant = run_config(path, config)
    maneuver = recorded_maneuver(rec, cfg)
    name = estimator or (info.estimator if info is not None else None)
    if name is None:
        name = maneuver.live[0]['estimator'] if maneuver.live else cfg.estimator.name
    check_choice('--estimator', name, sorted(ESTIMATORS))
    cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, name=name))
    k_star, windows = run_estimates(cfg, name, maneuver.torque_n_m, maneuver.moment_n_m)
    true = modal_model(plant).flexible_omega_rad_s
    live_by_n = {}
    for e in maneuver.live:
        live_by_n[e.get('n_samples')] = e
    rows = []
    for w in windows:
        live = live_by_n.get(w.n_samples)
        est = w.estimate
        row = {'window': w.window, 'n_samples': w.n_samples,
               'omega_1_rad_s': None if est is None else est.omega_1_rad_s,
               'omega_2_rad_s': None if est is None else est.omega_2_rad_s,
               'static_gain_n_m_per_n_m': None if est is None else est.static_gain_n_m_per_n_m,
               'omega_1_error_ratio': (None if est is None
                                       else est.omega_1_rad_s / float(true[0]) - 1.0),
               'error': w.error, 'compute_time_s': w.compute_time_s,
               'live': None if live is None else {
                   key: live.get(key) for key in ('estimator', 'omega_1_rad_s',
                                                  'omega_2_rad_s', 'static_gain_n_m_per_n_m',
                                                  'level', 'message')}}
        row['equal_to_live'] = bool(
            live is not None and est is not None and live.get('estimator') == name
            and live.get('omega_1_rad_s') == est.omega_1_rad_s
            and live.get('omega_2_rad_s') == est.omega_2_rad_s)
        rows.append(row)
    dt = cfg.maneuver.dt_s
    return {'file': str(path), 'estimator': name, 'maneuver_start_ns': maneuver.start_ns,
            'k_star': k_star, 't_star_s': None if k_star is None else k_star * dt,
            'omega_1_true_rad_s': float(true[0]), 'omega_2_true_rad_s': float(true[1]),
            'run': None if info is None else _run_dict(info), 'windows': rows}


def _run_dict(info: RunInfo) -> dict:
    return {'controller': info.controller, 'estimator': info.estimator, 'seed': info.seed,
            'mode': info.mode, 'source': info.source,
            'package_version': info.package_version, 'created_utc': info.created_utc,
            'plant_ei_n_m2': info.plant.flexural_rigidity_n_m2,
            'model_ei_n_m2': info.config.plant.flexural_rigidity_n_m2,
            'plant_changes': info.plant.changes_from(info.config.plant),
            'plant': info.plant.describe_changes(info.config.plant)}


def _print_estimates(out: dict) -> None:
    run = out['run']
    if run is None:
        print('run: no adl_slew.run metadata in the file: default configuration, plant = model')
    else:
        print(f'run: {run["controller"]} (estimator {run["estimator"]}), seed {run["seed"]}, '
              f'plant EI {run["plant_ei_n_m2"]:.5g} N m^2 '
              f'(x{run["plant_ei_n_m2"] / run["model_ei_n_m2"]:.3f} of the model), plant '
              f'{run["plant"]}, {run["mode"]} ({run["source"]})')
    if out['k_star'] is None:
        print('t*: the measured moment never reached the trigger level: no window')
        return
    print(f'estimator {out["estimator"]}; maneuver start {out["maneuver_start_ns"] / 1e9:.6f} s; '
          f't* = {out["t_star_s"]:.3f} s (sample {out["k_star"]}); true omega_1 = '
          f'{out["omega_1_true_rad_s"]:.4f} rad/s, omega_2 = {out["omega_2_true_rad_s"]:.4f} '
          'rad/s')
    print(f'{"window":10s} {"n":>5s} {"omega_2 [rad/s]":>15s} {"omega_1 [rad/s]":>15s} '
          f'{"err w1":>8s} | {"live omega_1":>12s} {"live omega_2":>12s} {"live est":>9s} '
          f'{"equal":>5s}')

    def num(value, width, digits=4):
        return f'{value:{width}.{digits}f}' if value is not None else f'{"-":>{width}s}'
    for row in out['windows']:
        live = row['live'] or {}
        err = (f'{100 * row["omega_1_error_ratio"]:+7.2f}%'
               if row['omega_1_error_ratio'] is not None else f'{"-":>8s}')
        print(f'{row["window"]:10s} {row["n_samples"]:5d} {num(row["omega_2_rad_s"], 15)} '
              f'{num(row["omega_1_rad_s"], 15)} {err} | '
              f'{num(live.get("omega_1_rad_s"), 12)} {num(live.get("omega_2_rad_s"), 12)} '
              f'{str(live.get("estimator", "-")):>9s} '
              f'{"yes" if row["equal_to_live"] else "no":>5s}')
        if row['error']:
            print(f'{"":10s} failed: {row["error"]}')


def build_parser() -> argparse.ArgumentParser:
    parser = command.ArgumentParser(
        prog='adl-slew estimate',
        description='Re-run a frequency estimator on a recorded run (MCAP) with the live '
        'windows (t* and the refinements) and show it beside the live estimate.')
    parser.add_argument('file', metavar='FILE.mcap', help='a recording (graph or offline)')
    parser.add_argument('--estimator', default=None,
                        help=f'one of {sorted(ESTIMATORS)} (default: the run\'s)')
    parser.add_argument('--config', default=None,
                        help='configuration YAML instead of the one recorded in the file')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def main(argv=None) -> int:
    """``adl-slew estimate FILE.mcap [--estimator NAME] [--config YAML] [--json]``."""
    from adl_slew.command import run_command

    args = build_parser().parse_args(argv)
    return run_command('adl-slew estimate', _estimate_command, args)


def _estimate_command(args) -> None:
    out = estimate_recording(args.file, args.estimator, args.config)
    if args.json:
        print(json.dumps(out))
    else:
        _print_estimates(out)


if __name__ == '__main__':
    sys.exit(main())
