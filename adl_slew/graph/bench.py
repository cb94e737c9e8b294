"""``adl-slew bench``: the node graph on torque plans, in real time and in lockstep.

Every figure comes from runs made by this command through
:func:`adl_slew.graph.bringup.run_bringup` (the five processes of ``adl-slew bringup``), with
the recording kept and ``ADL_SLEW_TIMING_DIR`` set so that ``plant_sim`` and
``adl_controller`` write their timing when they stop. For each plant EI scale and seed the
bench runs ADL once in lockstep (the reference) and once in real time per condition:

- ``idle``: nothing added (the machine's own load, printed with every run);
- ``busy``: one core kept busy by a pure-Python busy loop the bench starts before the run
  and stops after it;
- ``loss``: 5 % of the DAQ readings dropped (``plant_sim`` ``fault_drop_ratio``, from a
  parameter file, as ``adl-slew faults`` does; real time only: lockstep refuses drops).

Figures (the computations are the pure functions of this module, over plain data):

(a)/(b) max root moment and residual over the allowable level (the bringup's summary), each
    beside the lockstep run with the same seed and scale (difference), and the flags;
(c) plan execution, from the recording's ``driver/plan_events``, ``torque_plan`` and ground
    truth (:func:`plan_execution`): revisions, late revisions and late samples, the lead
    time (first sample - arrival sample) p50 / p1 / min, and whether every switch happened at
    its planned sample where its revision was in time (the driver replayed from the recorded
    plans against the applied torque); the driver's own clock in real time
    (:func:`driver_clock`): the share of samples published within 0.5 ms of their tick;
(d) lockstep speed (simulated maneuver and residual window / wall time from ``~/start`` to
    ``done``) and start-up (bringup start to a connected graph: the listen for another rig,
    then the nodes' part from their release at the start gate), beside the transport floor
    measured in the same run (:mod:`adl_slew.graph.bench_floor`).

``--plant-*`` (all of ``adl-slew bringup``'s but EI, which ``--scales`` sets) give the
simulated plant the other mismatches, the same in every run, the model unchanged.

``os.getloadavg()`` is printed with every run: this 2-core machine is shared, and its load
changes every real-time figure.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from adl_slew import command
from adl_slew.core.plan import TorquePlan
from adl_slew.nodes.base import TIMING_DIR_ENV

SCALES = (0.6, 0.8, 1.0, 1.2, 1.4)
SEEDS = (0, 1, 2)
CONDITIONS = ('idle', 'busy', 'loss')
#: DAQ readings dropped in the ``loss`` condition [-].
LOSS_RATIO = 0.05
#: A sample counts as on its tick when published within this of it [s].
TICK_TOLERANCE_S = 0.5e-3
#: Longest wall time of one maneuver from ``~/start`` before the bench gives up on it [s]
#: (the ADL maneuver and its residual window take ~5.5 s of simulated time).
RUN_TIMEOUT_S = 120.0
#: Figures the design aims at (printed beside the measured ones, never asserted).
GOAL_MAX_RATIO = 1.00
GOAL_RESIDUAL_RATIO = 0.05
GOAL_LOCKSTEP_DIFF = 0.02
GOAL_CLOCK_RATIO = 0.999
GOAL_LOCKSTEP_SPEED_RATIO = 5.0
GOAL_STARTUP_S = 2.0
NODE_NAMES = ('plant_sim', 'adl_controller')


# ----------------------------------------------------------------------------- figures
def percentiles(values, qs=(50, 1)) -> dict:
    """``{'n', 'p<q>', 'min', 'max'}`` of ``values`` (None each when empty)."""
    data = np.asarray([v for v in values if v is not None], dtype=float)
    out = {'n': int(data.size)}
    for q in qs:
        out[f'p{q:g}'] = float(np.percentile(data, q)) if data.size else None
    out['min'] = float(data.min()) if data.size else None
    out['max'] = float(data.max()) if data.size else None
    return out


def driver_origin_ns(events: list, sample_rate_hz: float) -> int | None:
    """Stamp of the driver's sample 0, from its plan events (stamped at their arrival sample).

    None without an event that names its arrival sample.
    """
    for ev in events:
        if ev.get('arrival_sample') is not None and ev.get('stamp_ns') is not None:
            return int(ev['stamp_ns']) - int(round(ev['arrival_sample'] * 1e9
                                                   / sample_rate_hz))
    return None


def plan_on_driver_grid(plan: dict, origin_ns: int, sample_rate_hz: float) -> TorquePlan:
    """A recorded ``torque_plan`` (``stamp_ns``, ``points`` [[offset ns, torque]]) as a
    :class:`TorquePlan` in samples of the driver's grid from ``origin_ns``."""
    samples = tuple(int(round((plan['stamp_ns'] + offset - origin_ns) * sample_rate_hz / 1e9))
                    for offset, _ in plan['points'])
    return TorquePlan(samples, tuple(float(t) for _, t in plan['points']))


def lead_times(events: list, sample_rate_hz: float) -> dict:
    """Revision counts and lead times from the driver's plan events.

    Parameters
    ----------
    events : list of dict
        ``driver/plan_events`` values: ``first_sample``, ``arrival_sample`` (the next sample
        to execute when the revision arrived), ``late_samples``, ``refused``.
    sample_rate_hz : float
        Sample rate [Hz].

    Returns
    -------
    dict
        ``revisions`` (events), ``refused``, ``late`` (revisions with late samples),
        ``late_samples`` (sum), ``late_first_samples`` (the first changed sample of each
        late revision, on the driver's grid), and ``lead_ms``: :func:`percentiles` (p50, p1,
        min) of (first_sample - arrival_sample) [ms] over the revisions not refused
        (negative: late).
    """
    leads = [(ev['first_sample'] - ev['arrival_sample']) * 1e3 / sample_rate_hz
             for ev in events if not ev.get('refused') and ev.get('first_sample') is not None]
    return {'revisions': len(events),
            'refused': sum(1 for ev in events if ev.get('refused')),
            'late': sum(1 for ev in events if (ev.get('late_samples') or 0) > 0),
            'late_samples': int(sum(ev.get('late_samples') or 0 for ev in events)),
            'late_first_samples': [ev['first_sample'] for ev in events
                                   if (ev.get('late_samples') or 0) > 0],
            'lead_ms': percentiles(leads)}


def _pair(plans: list, events: list, origin_ns: int, rate: float) -> tuple:
    """Each accepted event with its recorded plan (same first sample, in order); the count of
    events without a recorded plan."""
    grid = [plan_on_driver_grid(p, origin_ns, rate) for p in plans]
    pairs, i, unmatched = [], 0, 0
    for ev in events:
        if ev.get('refused') or ev.get('first_sample') is None:
            continue
        j = next((j for j in range(i, len(grid)) if grid[j].first == ev['first_sample']), None)
        if j is None:
            unmatched += 1
            continue
        pairs.append((ev, grid[j]))
        i = j + 1
    return pairs, unmatched


def _replay(pairs: list, samples, in_time: bool) -> np.ndarray:
    """Torque of each sample in ``samples`` under the contract: a revision replaces the plan
    from its first sample on, or from its arrival sample if it came later (``in_time``: from
    its first sample always); the last revision published that applies to a sample wins;
    zero before any."""
    samples = np.asarray(samples, dtype=np.int64)
    out = np.zeros(samples.size)
    for ev, plan in pairs:
        start = plan.first if in_time else max(plan.first, ev['arrival_sample'])
        hit = samples >= start
        # The plan's value at each sample: its last point at or before it (as value_at).
        point = np.searchsorted(plan.samples, samples[hit], side='right') - 1
        out[hit] = np.asarray(plan.torque_n_m)[point]
    return out


def plan_execution(plans: list, events: list, truth_stamp_ns, truth_torque_n_m,
                   sample_rate_hz: float) -> dict:
    """Whether the driver applied the plans: replayed from the recording, sample by sample.

    Parameters
    ----------
    plans : list of dict
        Recorded ``torque_plan`` revisions in order (``stamp_ns``, ``points``).
    events : list of dict
        Recorded ``driver/plan_events`` values in order (with ``stamp_ns``).
    truth_stamp_ns, truth_torque_n_m : array_like
        Ground truth stamps [ns] and applied torque [N m].
    sample_rate_hz : float
        Sample rate [Hz].

    Returns
    -------
    dict
        ``samples`` (ground truth samples checked), ``unmatched`` (events without a recorded
        plan), ``mismatched`` (samples whose applied torque differs from the driver replayed
        with the recorded arrivals: 0 when the driver executes the plans),
        ``switches`` (torque changes of the plans as planned, every revision in time),
        ``switches_on_plan`` (of those, at their planned sample in the ground truth),
        ``off_plan_samples`` (samples off the planned torque) and ``off_plan_in_time``
        (of those, outside every late revision's [first, arrival) window: 0 when every switch
        whose revision arrived in time happened at its planned sample).
    """
    stamps = np.asarray(truth_stamp_ns, dtype=np.int64)
    applied = np.asarray(truth_torque_n_m, dtype=float)
    origin = driver_origin_ns(events, sample_rate_hz)
    empty = {'samples': 0, 'unmatched': 0, 'mismatched': None, 'switches': 0,
             'switches_on_plan': 0, 'off_plan_samples': None, 'off_plan_in_time': None}
    if origin is None or stamps.size == 0:
        return empty
    k = np.round((stamps - origin) * sample_rate_hz / 1e9).astype(np.int64)
    pairs, unmatched = _pair(plans, events, origin, sample_rate_hz)
    executed = _replay(pairs, k, in_time=False)
    planned = _replay(pairs, k, in_time=True)
    late = np.zeros(k.size, dtype=bool)
    for ev, plan in pairs:
        if ev['arrival_sample'] > plan.first:
            late |= (k >= plan.first) & (k < ev['arrival_sample'])
    off = planned != applied
    consecutive = np.diff(k) == 1
    switch = np.zeros(k.size, dtype=bool)
    switch[1:] = consecutive & (planned[1:] != planned[:-1])
    on_plan = switch.copy()
    on_plan[1:] &= ~off[1:] & ~off[:-1]
    return {'samples': int(k.size), 'unmatched': unmatched,
            'mismatched': int(np.sum(executed != applied)),
            'switches': int(switch.sum()), 'switches_on_plan': int(on_plan.sum()),
            'off_plan_samples': int(off.sum()), 'off_plan_in_time': int(np.sum(off & ~late))}


def driver_clock(plant: dict, first: int = 0, count: int | None = None,
                 tolerance_s: float = TICK_TOLERANCE_S) -> dict:
    """How well the driver kept its own sample clock in real time.

    Parameters
    ----------
    plant : dict
        ``plant_sim``'s timing: ``sample_rate_hz``, ``t0_steady_ns`` (steady time of sample
        0's tick) and ``sample_steady_ns`` (steady time sample k was published, index k).
    first, count : int
        The samples judged: ``first`` .. ``first + count - 1`` (default: all).
    tolerance_s : float
        Largest distance from the tick t0 + k / rate that counts as on time [s].

    Returns
    -------
    dict
        ``samples``, ``within`` (published within ``tolerance_s`` of their tick),
        ``within_ratio``, and ``offset_ms``: p50 / p99 / max of (publication - tick) [ms].
    """
    published = np.asarray(plant.get('sample_steady_ns') or [], dtype=np.int64)
    t0 = plant.get('t0_steady_ns')
    end = published.size if count is None else min(published.size, first + count)
    ks = np.arange(max(0, first), end)
    if t0 is None or ks.size == 0:
        return {'samples': 0, 'within': 0, 'within_ratio': None,
                'offset_ms': percentiles([], (50, 99))}
    offset = (published[ks] - t0 - ks * (1e9 / plant['sample_rate_hz'])) * 1e-9
    within = int(np.sum(np.abs(offset) <= tolerance_s))
    return {'samples': int(ks.size), 'within': within, 'within_ratio': within / ks.size,
            'offset_ms': percentiles(1e3 * offset, (50, 99))}


def packet_clock(plant: dict, first: int = 0, count: int | None = None,
                 tolerance_s: float = TICK_TOLERANCE_S) -> dict:
    """How late the driver's packet timer got to each packet, against its newest sample's tick.

    The driver publishes its samples in packets (``plant_sim`` ``packet_period_s``): one
    timer wake-up, scheduled ``timer_lead_s`` before the tick of the packet's newest sample,
    waits for that tick and publishes every sample due by then. ``plant_sim`` records, per
    packet, the newest sample and the steady time it was ready to publish it; the lateness
    is that time minus the tick t0 + k / rate. (The publication delay of each sample, which
    also holds the packet period and the publishing itself, is :func:`driver_clock`.)

    Returns
    -------
    dict
        ``packets`` (whose newest sample is in ``first`` .. ``first + count - 1``), ``within``
        (late by at most ``tolerance_s``), ``within_ratio`` and ``late_ms``: p50 / p99 / max.
    """
    newest = np.asarray(plant.get('packet_newest') or [], dtype=np.int64)
    ready = np.asarray(plant.get('packet_ready_ns') or [], dtype=np.int64)
    t0 = plant.get('t0_steady_ns')
    keep = newest >= max(0, first)
    if count is not None:
        keep &= newest < first + count
    if t0 is None or not keep.any():
        return {'packets': 0, 'within': 0, 'within_ratio': None,
                'late_ms': percentiles([], (50, 99))}
    late = (ready[keep] - t0 - newest[keep] * (1e9 / plant['sample_rate_hz'])) * 1e-9
    within = int(np.sum(late <= tolerance_s))
    return {'packets': int(late.size), 'within': within, 'within_ratio': within / late.size,
            'late_ms': percentiles(1e3 * late, (50, 99))}


def maneuver_samples(plant: dict, status: dict) -> tuple:
    """(first sample, count) of the maneuver on the driver's grid, from the plant's
    ``start_ns`` and the controller's last status (``maneuver_start_ns``, ``samples``);
    ``(0, None)`` (every sample) when either is unknown."""
    start, origin = status.get('maneuver_start_ns'), plant.get('start_ns')
    if start is None or origin is None:
        return 0, None
    first = int(round((start - origin) * plant['sample_rate_hz'] / 1e9))
    return first, status.get('samples')


def estimate_margins(controller: dict, status: dict, latency_samples: list) -> list:
    """Each estimate of the maneuver as the controller's timing saw it arrive: its window
    (``initial``, ``refined_1``, ... in window order), length ``n``, ``margin`` = n + L - the
    sample the controller had observed at its arrival [samples] (negative: later than the
    modelled latency L of that window, ``latency_samples`` in window order, applied on
    arrival: ``estimates_late``) and the estimator's ``compute_ms``. Empty without the
    timing or the maneuver's start."""
    from adl_slew.core.maneuver import window_name

    start = status.get('maneuver_start_ns')
    arrived = sorted((e for e in controller.get('estimates', [])
                      if start is not None and e.get('maneuver_start_ns') == start
                      and e.get('n_samples') is not None), key=lambda e: e['n_samples'])
    return [{'window': window_name(i), 'n': e['n_samples'],
             'margin': e['n_samples'] + latency_samples[min(i, len(latency_samples) - 1)]
             - e['k_observed'],
             'compute_ms': (None if e.get('compute_time_s') is None
                            else 1e3 * e['compute_time_s'])}
            for i, e in enumerate(arrived)]


def speed_ratio(simulated_s: float | None, wall_s: float | None) -> float | None:
    """Simulated time / wall time (None when either is unknown or the wall time is 0)."""
    if not simulated_s or not wall_s or wall_s <= 0:
        return None
    return simulated_s / wall_s


def beside_lockstep(rows: list) -> list:
    """Each real-time row with its lockstep reference's figures and the differences.

    Rows are dicts with ``mode``, ``ei_scale``, ``seed``, ``max_root_moment_ratio`` and
    ``residual_ratio``; a real-time row gets ``lockstep_max_ratio``,
    ``lockstep_residual_ratio``, ``max_ratio_diff`` and ``residual_ratio_diff`` (real time
    minus lockstep; None where a figure is missing). Lockstep rows are returned as they are.
    """
    ref = {(r['ei_scale'], r['seed']): r for r in rows if r['mode'] == 'lockstep'}

    def diff(a, b):
        return None if a is None or b is None else a - b
    out = []
    for row in rows:
        if row['mode'] == 'lockstep':
            out.append(row)
            continue
        lock = ref.get((row['ei_scale'], row['seed']), {})
        out.append(dict(row, lockstep_max_ratio=lock.get('max_root_moment_ratio'),
                        lockstep_residual_ratio=lock.get('residual_ratio'),
                        max_ratio_diff=diff(row.get('max_root_moment_ratio'),
                                            lock.get('max_root_moment_ratio')),
                        residual_ratio_diff=diff(row.get('residual_ratio'),
                                                 lock.get('residual_ratio'))))
    return out


def condition_summary(rows: list) -> list:
    """Per (mode, condition): runs, worst max ratio, worst residual, worst |difference to
    lockstep|, runs flagged ``fallback_model``, runs with an error; rows as
    :func:`beside_lockstep` returns them."""
    out = []
    for key in dict.fromkeys((r['mode'], r['condition']) for r in rows):
        group = [r for r in rows if (r['mode'], r['condition']) == key]

        def worst(name, group=group):
            values = [abs(r[name]) if name.endswith('diff') else r[name]
                      for r in group if r.get(name) is not None]
            return max(values) if values else None
        out.append({'mode': key[0], 'condition': key[1], 'runs': len(group),
                    'max_ratio': worst('max_root_moment_ratio'),
                    'residual_ratio': worst('residual_ratio'),
                    'max_ratio_diff': worst('max_ratio_diff'),
                    'residual_ratio_diff': worst('residual_ratio_diff'),
                    'fallback_model': sum(1 for r in group
                                          if 'fallback_model' in (r.get('flags') or ())),
                    'errors': sum(1 for r in group if r.get('error'))})
    return out


def _params_file(path: Path, values: dict) -> Path:
    """Write a ROS 2 parameter file: ``{node: {parameter: value}}`` for nodes in any
    namespace."""
    import yaml

    path.write_text(yaml.safe_dump({f'/**/{node}': {'ros__parameters': params}
                                    for node, params in values.items()}))
    return path


def loss_params(folder: Path) -> Path:
    """A ROS 2 parameter file that makes ``plant_sim`` drop :data:`LOSS_RATIO` of its DAQ
    readings (seeded)."""
    return _params_file(Path(folder) / 'daq_loss.yaml', {'plant_sim': {
        'fault_drop_ratio': LOSS_RATIO, 'fault_seed': 11}})


#: The nodes of the real-time chain (``realtime_priority``; the recorder keeps its own).
CHAIN_NODES = ('plant_sim', 'sensor_publisher', 'etfe_estimator', 'adl_controller')


def priority_params(folder: Path, priority: int) -> Path:
    """A ROS 2 parameter file giving the real-time chain's nodes ``realtime_priority``."""
    return _params_file(Path(folder) / 'priority.yaml',
                        {name: {'realtime_priority': int(priority)} for name in CHAIN_NODES})


# ----------------------------------------------------------------------------- runs
@contextlib.contextmanager
def busy_core(active: bool = True):
    """One core kept busy (a pure-Python busy loop in its own process group) while inside."""
    if not active:
        yield None
        return
    proc = subprocess.Popen([sys.executable, '-c', 'while True: pass'],
                            stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        yield proc
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


class RunTimeout(RuntimeError):
    """A maneuver did not finish within the bench's deadline."""


def _hooks(timeout_s: float):
    from adl_slew.graph.bringup import BringupHooks

    class Hooks(BringupHooks):
        """Times of start-up, start and done; the last status; a deadline on the maneuver."""

        def __init__(self):
            self.t_begin = time.monotonic()
            self.t_started = self.t_ready = self.t_done = None
            self.monitor = None
            self.summary: dict | None = None
            self.cut_short: list = []

        @property
        def status(self) -> dict:
            return dict(self.monitor.status) if self.monitor is not None else {}

        def on_started(self, processes) -> None:
            self.t_started = time.monotonic()

        def on_ready(self, processes, monitor) -> None:
            self.monitor, self.t_ready = monitor, time.monotonic()

        def on_spin(self, processes, monitor) -> None:
            if monitor.status.get('state') == 'done':
                self.t_done = self.t_done or time.monotonic()
            elif time.monotonic() - self.t_ready > timeout_s:
                raise RunTimeout(f'the maneuver did not finish within {timeout_s:g} s of wall '
                                 f'time (controller state {monitor.status.get("state")!r}, '
                                 f'phase {monitor.status.get("phase")!r})')

        def on_summary(self, summary) -> None:
            self.summary = summary

        def on_stopped(self, codes, cut_short) -> None:
            self.cut_short = list(cut_short)

    return Hooks()


def _recording_figures(path: Path, rate: float) -> dict:
    from adl_slew.recording.mcap_files import read_recording

    rec = read_recording(path)
    return {'plan_events': lead_times(rec.plan_events, rate),
            'plans_recorded': len(rec.plans),
            'execution': plan_execution(rec.plans, rec.plan_events,
                                        rec.ground_truth['stamp_ns'],
                                        rec.ground_truth['torque_n_m'], rate)}


def run_once(mode: str, ei_scale: float, seed: int, condition: str = 'idle',
             controller: str = 'adl', timeout_s: float = RUN_TIMEOUT_S,
             realtime_priority: int = 0, listen_s: float | None = None,
             plant: dict | None = None) -> dict:
    """One bringup run; its figures (see the module docstring); ``realtime_priority``: the
    chain's nodes' parameter of that name (0: not given); ``listen_s``: the bringup's
    ``--listen-s`` (None: its default); ``plant``: the other mismatches of the simulated
    plant (``PlantParams.with_changes`` keywords but ``ei_scale``; None: none).

    A run whose graph fails or times out has ``error`` set and the figures the recording and
    the timing files still give.
    """
    from adl_slew.core.params import estimation_window_latencies_s, load_config
    from adl_slew.graph.bringup import BringupError, build_parser, run_bringup

    cfg = load_config()
    rate = cfg.maneuver.sample_rate_hz
    hooks = _hooks(timeout_s)
    saved = os.environ.get(TIMING_DIR_ENV)
    load_before = os.getloadavg()
    row = {'mode': mode, 'condition': condition, 'controller': controller,
           'ei_scale': ei_scale, 'seed': seed, 'error': None,
           'loadavg_before': list(load_before)}
    extra = command.plant_argv(plant or {})
    if extra:
        row['plant'] = dict(plant)
    with tempfile.TemporaryDirectory(prefix='adl_slew_bench_') as folder:
        record = Path(folder) / 'run.mcap'
        argv = ['--controller', controller, '--mode', mode, '--seed', str(seed),
                '--plant-ei-scale', repr(ei_scale), '--record', str(record), '--json',
                *extra]
        if condition == 'loss':
            argv += ['--params-file', str(loss_params(Path(folder)))]
        if realtime_priority:
            argv += ['--params-file', str(priority_params(Path(folder), realtime_priority))]
        row['realtime_priority'] = realtime_priority
        if listen_s is not None:
            argv += ['--listen-s', repr(listen_s)]
        timing_dir = Path(folder) / 'timing'
        timing_dir.mkdir()
        os.environ[TIMING_DIR_ENV] = str(timing_dir)
        try:
            with busy_core(condition == 'busy'):
                run_bringup(build_parser().parse_args(argv), out=open(os.devnull, 'w'),
                            hooks=hooks)
        except (BringupError, RunTimeout, ValueError) as exc:
            # With the tail of the failing node's log that bringup errors carry.
            row['error'] = f'{type(exc).__name__}: {exc}'[:2000]
        finally:
            if saved is None:
                os.environ.pop(TIMING_DIR_ENV, None)
            else:
                os.environ[TIMING_DIR_ENV] = saved
        row['loadavg_after'] = list(os.getloadavg())
        timing = {name: json.loads((timing_dir / f'{name}.json').read_text())
                  for name in NODE_NAMES if (timing_dir / f'{name}.json').is_file()}
        if record.is_file():
            try:
                row.update(_recording_figures(record, rate))
            except ValueError as exc:
                row['recording_error'] = str(exc)[:300]
    status = hooks.status
    summary = hooks.summary or {}
    # Nodes whose rclpy teardown hung and that ended on their own after the maneuver.
    row['teardown_cut_short'] = hooks.cut_short
    if realtime_priority and hooks.monitor is not None:
        # What each node of the chain says it got (SCHED_FIFO n, refused: why, or normal).
        row['scheduling'] = {name: hooks.monitor.diagnostics.get(name, {}).get('scheduling')
                             for name in CHAIN_NODES}
    row.update({'startup_s': (hooks.t_ready - hooks.t_begin) if hooks.t_ready else None,
                # Of which: the listen for another rig (the node processes import meanwhile,
                # at their start gate), and the nodes' own part (their release at the gate to
                # a connected graph).
                'listen_s': (hooks.t_started - hooks.t_begin) if hooks.t_started else None,
                'nodes_startup_s': ((hooks.t_ready - hooks.t_started)
                                    if hooks.t_ready and hooks.t_started else None),
                'wall_time_s': summary.get('wall_time_s'),
                'simulated_s': (status.get('samples') or 0) / rate or None,
                'flags': summary.get('flags', status.get('flags')),
                'max_root_moment_ratio': summary.get('max_root_moment_ratio'),
                'residual_ratio': summary.get('residual_ratio'),
                'plan_counts': status.get('plan'), 'inputs': status.get('inputs')})
    row['speed_ratio'] = speed_ratio(row['simulated_s'], row['wall_time_s'])
    if 'adl_controller' in timing:
        row['estimates'] = estimate_margins(
            timing['adl_controller'], status,
            [int(round(s * rate))
             for s in estimation_window_latencies_s(cfg.estimator, cfg.controller)])
    plant = timing.get('plant_sim')
    if plant is not None and mode == 'realtime':
        first, count = maneuver_samples(plant, status)
        if row.get('plan_events') and count is not None:
            # Where each late revision's first change fell, from the maneuver's sample 0.
            row['plan_events']['late_at_ms'] = [
                (k - first) * 1e3 / rate for k in row['plan_events']['late_first_samples']]
        row['driver_clock'] = driver_clock(plant, first, count)
        row['driver_clock_all'] = driver_clock(plant)
        row['packet_clock'] = packet_clock(plant, first, count)
    return row


def plan_runs(scales, seeds, conditions) -> list:
    """(mode, scale, seed, condition) of every run, in order: per scale and seed the
    lockstep reference, then real time in each condition."""
    out = []
    for scale in scales:
        for seed in seeds:
            out.append(('lockstep', scale, seed, 'idle'))
            out += [('realtime', scale, seed, c) for c in conditions]
    return out


# ----------------------------------------------------------------------------- report
def _f(value, fmt='.3f') -> str:
    return '-' if value is None else format(value, fmt)


def _pct(value) -> str:
    return '-' if value is None else f'{100 * value:.2f} %'


def report(rows: list, floor: list, out=sys.stdout) -> None:
    """Print the runs, the summary per condition and the floor."""
    given = sorted({r.get('realtime_priority') or 0 for r in rows})
    if given != [0]:
        got = sorted({f'{name}: {how}' for r in rows if r['mode'] == 'realtime'
                      for name, how in (r.get('scheduling') or {}).items()})
        print(f'\nrealtime_priority {given} for {", ".join(CHAIN_NODES)}; real-time runs got: '
              + ('; '.join(got) or 'no report'), file=out)
    print('\n(a)/(b) ADL: max root moment and residual / allowable (real time - lockstep, same '
          f'seed and scale); goal <= {GOAL_MAX_RATIO:.2f}x, <= {_pct(GOAL_RESIDUAL_RATIO)}, '
          f'within {GOAL_LOCKSTEP_DIFF}x', file=out)
    for r in rows:
        line = (f'  {r["mode"]:8s} {r["condition"]:4s} EI x {r["ei_scale"]:.1f} seed '
                f'{r["seed"]}: max {_f(r.get("max_root_moment_ratio"))}x, residual '
                f'{_pct(r.get("residual_ratio"))}')
        if r['mode'] == 'realtime':
            line += (f' (diff {_f(r.get("max_ratio_diff"), "+.3f")}x, '
                     f'{_f(r.get("residual_ratio_diff"), "+.4f")})')
        line += (f'; flags {r.get("flags")}; load avg {r["loadavg_before"][0]:.2f} -> '
                 f'{r["loadavg_after"][0]:.2f}')
        print(line, file=out)
        if r.get('error'):
            print(f'      FAILED: {r["error"].splitlines()[0][:300]}', file=out)
    margins = {}
    for r in rows:
        if r['mode'] == 'realtime':
            for e in r.get('estimates') or []:
                margins.setdefault(e['window'], []).append(e)
    if margins:
        print('  estimates in real time: margin = n + L (the window\'s modelled latency) - '
              'the sample the controller had observed at arrival [samples] (< 0: late, '
              'applied on arrival); estimator compute [ms]:', file=out)
    for window, items in margins.items():
        margin = [e['margin'] for e in items]
        compute = [e['compute_ms'] for e in items if e['compute_ms'] is not None]
        print(f'    {window:10s} {len(items)} run(s): margin min {min(margin)}, median '
              f'{float(np.median(margin)):g}; late {sum(m < 0 for m in margin)}; compute '
              f'median {_f(compute and float(np.median(compute)), ".1f")} max '
              f'{_f(compute and max(compute), ".1f")}', file=out)
    print('  per condition (worst over runs):', file=out)
    for s in condition_summary(rows):
        print(f'    {s["mode"]:8s} {s["condition"]:4s} {s["runs"]} run(s): max '
              f'{_f(s["max_ratio"])}x, residual {_pct(s["residual_ratio"])}, |diff| '
              f'{_f(s["max_ratio_diff"])}x / {_f(s["residual_ratio_diff"], ".4f")}; '
              f'fallback_model {s["fallback_model"]}; failed {s["errors"]}', file=out)
    print('\n(c) plan execution (recorded driver/plan_events and ground truth):', file=out)
    for r in rows:
        ev, ex = r.get('plan_events'), r.get('execution')
        if ev is None:
            print(f'  {r["mode"]:8s} {r["condition"]:4s} EI x {r["ei_scale"]:.1f} seed '
                  f'{r["seed"]}: no recording ({r.get("recording_error")})', file=out)
            continue
        lead = ev['lead_ms']
        late_at = ''.join(f' at {t:.0f}' for t in ev.get('late_at_ms') or [])
        line = (f'  {r["mode"]:8s} {r["condition"]:4s} EI x {r["ei_scale"]:.1f} seed '
                f'{r["seed"]}: {ev["revisions"]} revisions, {ev["late"]} late '
                f'({ev["late_samples"]} samples{late_at and ", first change" + late_at + " ms"}'
                f'), {ev["refused"]} refused; lead [ms] p50 '
                f'{_f(lead["p50"], ".1f")} p1 {_f(lead["p1"], ".1f")} min '
                f'{_f(lead["min"], ".1f")}; switches on plan {ex["switches_on_plan"]} of '
                f'{ex["switches"]}, off plan outside late windows {ex["off_plan_in_time"]}, '
                f'driver replay mismatches {ex["mismatched"]} of {ex["samples"]}')
        print(line, file=out)
        clock = r.get('driver_clock')
        if r['mode'] == 'realtime' and not (clock and clock['samples']):
            print('      driver clock: no plant_sim timing (the node did not write it on its '
                  'stop)', file=out)
        elif clock and clock['samples']:
            off = clock['offset_ms']
            packets = r.get('packet_clock') or {'packets': 0}
            if packets['packets']:
                late = packets['late_ms']
                print(f'      driver timer: {_pct(packets["within_ratio"])} of '
                      f'{packets["packets"]} packets within {TICK_TOLERANCE_S * 1e3:g} ms of '
                      f'their newest sample\'s tick (goal >= {_pct(GOAL_CLOCK_RATIO)}); late '
                      f'[ms] p50 {_f(late["p50"])} p99 {_f(late["p99"])} max '
                      f'{_f(late["max"])}', file=out)
            print(f'      sample publication: {_pct(clock["within_ratio"])} of '
                  f'{clock["samples"]} maneuver samples within {TICK_TOLERANCE_S * 1e3:g} ms of '
                  f'their tick (all samples {_pct(r["driver_clock_all"]["within_ratio"])}; '
                  f'the packet period is in it); delay [ms] p50 {_f(off["p50"])} p99 '
                  f'{_f(off["p99"])} max {_f(off["max"])}', file=out)
    print('\n(d) lockstep speed (simulated / wall, ~/start to done) and start-up:', file=out)
    for r in rows:
        if r['mode'] == 'lockstep':
            print(f'  EI x {r["ei_scale"]:.1f} seed {r["seed"]}: {_f(r["speed_ratio"], ".2f")}x'
                  f' ({_f(r["simulated_s"], ".2f")} s in {_f(r["wall_time_s"], ".2f")} s; goal'
                  f' >= {GOAL_LOCKSTEP_SPEED_RATIO:g}x); start-up {_f(r["startup_s"], ".1f")} s'
                  f' = listen {_f(r.get("listen_s"), ".1f")} s + nodes '
                  f'{_f(r.get("nodes_startup_s"), ".1f")} s (goal <= {GOAL_STARTUP_S:g} s)',
                  file=out)
    parts = (('startup_s', 'start-up'),
             ('listen_s', 'of which the listen for another rig'),
             ('nodes_startup_s', 'and the nodes (release at the gate to a connected graph)'))
    for key, what in parts:
        values = [r[key] for r in rows if r.get(key) is not None]
        if values:
            print(f'  {what} over all runs [s]: min {min(values):.2f}, median '
                  f'{float(np.median(values)):.2f}, max {max(values):.2f}', file=out)
    for f in floor:
        lat = f.get('latency_s') or {}
        text = (f'  transport floor, {f["mode"]} (bare rclpy, 3 hops; load avg '
                f'{f["load_avg_1min"]:.2f}): ')
        if f.get('error'):
            text += f'FAILED: {f["error"]}'
        elif f['mode'] == 'lockstep':
            speeds = [r['speed_ratio'] for r in rows
                      if r['mode'] == 'lockstep' and r.get('speed_ratio')]
            text += f'{f["speed_ratio"]:.2f}x real time (the old per-sample loop)'
            if speeds:
                text += f'; testbed / floor {np.mean(speeds) / f["speed_ratio"]:.2f}'
        else:
            text += (f'{_pct(f["on_time_ratio"])} of round trips within one sample; one-way '
                     f'budget: round trip p50 {_f(lat.get("p50") and 1e3 * lat["p50"])} ms, p99 '
                     f'{_f(lat.get("p99") and 1e3 * lat["p99"])} ms, max '
                     f'{_f(lat.get("max") and 1e3 * lat["max"])} ms (vs the plan lead above)')
        print(text, file=out)


def measure_floor(modes=('realtime', 'lockstep')) -> list:
    """The transport floor (:func:`adl_slew.graph.bench_floor.measure`) in each mode."""
    from adl_slew.graph.bench_floor import measure
    from adl_slew.graph.bringup import ros_environment

    out = []
    for mode in modes:
        sys.stderr.write(f'adl-slew bench: transport floor, {mode}\n')
        load = os.getloadavg()[0]
        try:
            row = measure(mode, env=ros_environment())
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            row = {'mode': mode, 'error': str(exc).splitlines()[0][:300]}
        row['load_avg_1min'] = load
        out.append(row)
    return out


def _floats(text: str, name: str, low: float, high: float) -> tuple:
    try:
        values = tuple(float(v) for v in text.split(','))
    except ValueError:
        values = ()
    if not values or not all(low <= v <= high for v in values):
        raise ValueError(f'{name} = {text!r} is not allowed; give comma-separated numbers in '
                         f'[{low:g}, {high:g}]')
    return values


def build_parser() -> argparse.ArgumentParser:
    parser = command.ArgumentParser(prog='adl-slew bench',
                                    description=__doc__.splitlines()[0])
    parser.add_argument('--scales', default=','.join(f'{s:g}' for s in SCALES),
                        help='plant EI scales, comma-separated (default 0.6,0.8,1,1.2,1.4)')
    parser.add_argument('--seeds', type=int, default=len(SEEDS),
                        help='seeds per scale: 0..N-1 (default 3)')
    parser.add_argument('--conditions', default=','.join(CONDITIONS),
                        help='real-time conditions, comma-separated from idle, busy (one core '
                        'kept busy by the bench), loss (5 %% DAQ loss); default all three')
    parser.add_argument('--busy', action='store_true',
                        help='only the busy condition (same as --conditions busy)')
    parser.add_argument('--no-floor', action='store_true',
                        help='skip the transport floor (bare rclpy relays, same run)')
    parser.add_argument('--timeout-s', type=float, default=RUN_TIMEOUT_S,
                        help=f'wall-time limit of one maneuver (default {RUN_TIMEOUT_S:g} s)')
    parser.add_argument('--realtime-priority', type=int, default=0,
                        help='realtime_priority of the chain\'s nodes (SCHED_FIFO 1-99 in real '
                        'time, if the machine grants it; default 0: the normal scheduler)')
    parser.add_argument('--listen-s', type=float, default=None,
                        help='the bringups\' --listen-s (default: theirs, 3.5 s)')
    parser.add_argument('--json', action='store_true', help='print the runs as JSON')
    # The simulated plant's other mismatches, the same in every run (--scales sets EI).
    command.add_plant_options(parser, skip=('ei_scale',))
    return parser


def plant_options(args) -> dict:
    """The ``--plant-*`` mismatches given (``PlantParams.with_changes`` keywords but
    ``ei_scale``), checked by the plant itself.

    Raises
    ------
    ValueError
        Naming the option, its value and the allowed range.
    """
    from adl_slew.core.params import load_config

    changes = command.plant_changes(args, skip=('ei_scale',))
    load_config().plant.with_changes(**changes)
    return command.given_changes(changes)


def options(args) -> tuple:
    """(scales, seeds, conditions) of ``args``.

    Raises
    ------
    ValueError
        Naming the option, its value and the allowed range.
    """
    scales = _floats(args.scales, '--scales', 0.1, 10.0)
    if not 1 <= args.seeds <= 100:
        raise ValueError(f'--seeds = {args.seeds} is not allowed; allowed range [1, 100]')
    conditions = ('busy',) if args.busy else tuple(args.conditions.split(','))
    bad = [c for c in conditions if c not in CONDITIONS]
    if bad or not conditions:
        raise ValueError(f'--conditions = {args.conditions!r} is not allowed; choose from '
                         f'{list(CONDITIONS)}, comma-separated')
    if not args.timeout_s > 0:
        raise ValueError(f'--timeout-s = {args.timeout_s!r} is not allowed; allowed range '
                         '(0, inf)')
    if not 0 <= args.realtime_priority <= 99:
        raise ValueError(f'--realtime-priority = {args.realtime_priority} is not allowed; '
                         'allowed range [0, 99]')
    if args.listen_s is not None:
        from adl_slew.graph.bringup import check_listen_s
        check_listen_s(args.listen_s)
    return scales, tuple(range(args.seeds)), tuple(dict.fromkeys(conditions))


def main(argv=None) -> int:
    """Entry point of ``adl-slew bench`` (``argv`` without the word ``bench``)."""
    args = build_parser().parse_args(argv)
    try:
        scales, seeds, conditions = options(args)
        plant = plant_options(args)
    except ValueError as exc:
        print(f'adl-slew bench: error: {command.one_line(exc)}', file=sys.stderr)
        return 2
    from adl_slew.graph.bringup import _Interrupted

    runs = plan_runs(scales, seeds, conditions)
    rows = []
    t0 = time.monotonic()
    try:
        for i, (mode, scale, seed, condition) in enumerate(runs):
            sys.stderr.write(f'adl-slew bench: run {i + 1}/{len(runs)}: {mode} {condition}, '
                             f'EI x {scale:g}, seed {seed}; load avg '
                             f'{os.getloadavg()[0]:.2f}\n')
            rows.append(run_once(mode, scale, seed, condition, timeout_s=args.timeout_s,
                                 realtime_priority=args.realtime_priority,
                                 listen_s=args.listen_s, plant=plant))
            if rows[-1]['error']:
                sys.stderr.write(f'adl-slew bench:   {rows[-1]["error"]}\n')
        floor = [] if args.no_floor else measure_floor()
    except (KeyboardInterrupt, _Interrupted):
        print('adl-slew bench: interrupted; all nodes stopped', file=sys.stderr)
        return 130
    rows = beside_lockstep(rows)
    elapsed = time.monotonic() - t0
    if args.json:
        print(json.dumps({'runs': rows, 'summary': condition_summary(rows), 'floor': floor,
                          'elapsed_s': elapsed, 'cpu_count': os.cpu_count()}))
    else:
        print(f'adl-slew bench: {len(rows)} run(s) in {elapsed:.0f} s on {os.cpu_count()} '
              f'cores; load avg now {", ".join(f"{v:.2f}" for v in os.getloadavg())}')
        if plant:
            print('simulated plant, every run (the model unchanged): EI from --scales, '
                  + ', '.join(f'{name} {value:g}' for name, value in plant.items()))
        report(rows, floor)
    return 1 if any(r['error'] for r in rows) else 0


if __name__ == '__main__':
    sys.exit(main())
