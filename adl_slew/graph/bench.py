"""``adl-slew bench``: real-time and lockstep benchmark of the node graph.

Every figure comes from runs made by this command, through
:func:`adl_slew.graph.bringup.run_bringup`
(the same five processes as ``adl-slew bringup``), with ``ADL_SLEW_TIMING_DIR`` set so that
``plant_sim`` and ``adl_controller`` write their per-sample timing when they shut down:

(a) real time at the sample rate: for each sample k the plant publishes (steady clock), the
    command that answers it (stamped k + 1) should arrive before the plant takes sample
    k + 1, which is when it is applied: the fraction of samples of the maneuver whose command
    did (a missing command counts as late), and the sample-to-command latency (publication of
    sample k to arrival of the command for k + 1, both at the plant) p50/p99/max; also how
    late the plant's own timer took the samples;
(b) ADL in real time: from the plant's publication of each estimator window's last sample
    (t* for the first) to the estimate's arrival at the controller, which applies it at
    once; against the t2 - t* budget of the same run;
(c) lockstep: simulated time of the run (maneuver and residual window) / wall time from
    ``~/start`` to ``done``, and the bringup's start-up time (process start to a connected
    graph) separately;
(d) CPU per node: user + system time of each node's process group from ``/proc/<pid>/stat``
    between ``~/start`` and ``done``, in seconds and in % of one core.

``--compare`` adds the executor and QoS variants (:data:`COMPARE`); ``os.getloadavg()`` is
printed with every run, since a loaded machine changes every figure here.
"""
from __future__ import annotations

import argparse
import dataclasses
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from adl_slew.core.controllers import CONTROLLERS
from adl_slew.nodes.base import EXECUTOR_ENV, EXECUTORS, STREAM_QOS_ENV, TIMING_DIR_ENV, stream_qos

NODE_NAMES = ('plant_sim', 'sensor_publisher', 'etfe_estimator', 'adl_controller', 'recorder')
MODES = ('realtime', 'lockstep')
#: The figures the real-time graph aims at.
GOAL_ON_TIME_RATIO = 0.999
GOAL_LATENCY_P99_S = 1e-3
GOAL_ESTIMATE_LATENCY_S = 2e-3
GOAL_LOCKSTEP_SPEED_RATIO = 3.0


@dataclasses.dataclass(frozen=True)
class Variant:
    """One configuration of the graph: mode, executor and 1 kHz stream QoS.

    Attributes
    ----------
    mode : str
        ``realtime`` or ``lockstep``.
    executor : str
        ``events`` (rclpy's EventsExecutor) or ``single`` (SingleThreadedExecutor).
    stream_qos : str
        ``''`` for the contract's (reliable, depth 1000), else ``RELIABILITY:DEPTH``.
    """

    mode: str
    executor: str = 'events'
    stream_qos: str = ''

    def __post_init__(self):
        for name, value, allowed in (('mode', self.mode, MODES),
                                     ('executor', self.executor, EXECUTORS)):
            if value not in allowed:
                raise ValueError(f'{name} = {value!r} is not allowed; choose one of '
                                 f'{list(allowed)}')
        stream_qos(self.stream_qos, '--stream-qos')

    @property
    def label(self) -> str:
        """Short name, e.g. ``realtime events reliable:1000``."""
        return f'{self.mode} {self.executor} {self.stream_qos or "reliable:1000"}'


#: The variants ``--compare`` adds to the default pair (real time and lockstep, events,
#: the contract's QoS). Best effort is not run in lockstep: one lost sample stalls it.
COMPARE = (Variant('realtime', 'single'), Variant('lockstep', 'single'),
           Variant('realtime', 'events', 'best_effort:1000'),
           Variant('realtime', 'events', 'reliable:10'),
           Variant('lockstep', 'events', 'reliable:10'),
           Variant('realtime', 'events', 'best_effort:10'))


# ----------------------------------------------------------------------------- statistics
def latency_stats(values_s) -> dict:
    """min, p50, p99 and max [s] and the count of a set of latencies (None when empty)."""
    values = np.asarray(values_s, dtype=float)
    if values.size == 0:
        return {'n': 0, 'min_s': None, 'p50_s': None, 'p99_s': None, 'max_s': None}
    return {'n': int(values.size), 'min_s': float(values.min()),
            'p50_s': float(np.percentile(values, 50)),
            'p99_s': float(np.percentile(values, 99)), 'max_s': float(values.max())}


def sample_index(stamp_ns: int, start_ns: int, sample_rate_hz: float) -> int:
    """Index of the sample stamped ``stamp_ns`` (as ``adl_slew.nodes.conversions``)."""
    return int(round((stamp_ns - start_ns) * sample_rate_hz / 1e9))


def command_timing(plant: dict) -> dict:
    """Sample-to-command figures from the plant's timing record.

    Parameters
    ----------
    plant : dict
        ``plant_sim``'s timing: ``mode``, ``start_ns`` (stamp of sample 0), ``sample_rate_hz``,
        ``sample_steady_ns`` (steady time [ns] at which sample k was published, index k) and
        ``commands_stamp_steady_ns`` (pairs of the command's stamp and its steady arrival
        time [ns]).

    Returns
    -------
    dict
        Over the samples from the first command's to the last command's: ``samples``, the
        number of them whose command arrived before the plant took the next sample
        (``on_time``, and ``on_time_ratio``), ``missing`` (never arrived); the latency from
        the publication of sample k to the arrival of the command for k + 1
        (:func:`latency_stats`, first arrival per sample); ``to_next_sample``, from the
        arrival of the command for k + 1 to the next sample the plant publishes (real time:
        sample k + 1, the slack, negative when late; lockstep: sample k + 2, since the plant
        publishes k + 1 on the command for k (two samples in flight) and k + 2 on the command
        for k + 1: the plant's own step); and ``tick_late`` (how late the plant published
        its samples against the first one's time plus k / rate).

        In lockstep every command arrives before the sample after it by construction
        (``on_time_ratio`` 1); the figures there are the loop's per-sample breakdown.
    """
    start = plant['start_ns']
    rate = float(plant['sample_rate_hz'])
    published = np.asarray(plant['sample_steady_ns'], dtype=np.int64)
    ahead = 1 if plant.get('mode') == 'lockstep' else 0
    arrival: dict = {}
    for stamp, steady in plant['commands_stamp_steady_ns']:
        j = sample_index(stamp, start, rate)
        if 1 <= j <= published.size and j not in arrival:
            arrival[j] = steady
    period_ns = 1e9 / rate
    late = (published - published[0] - np.arange(published.size) * period_ns) * 1e-9 \
        if published.size else np.array([])
    if not arrival:
        return {'samples': 0, 'on_time': 0, 'on_time_ratio': None, 'missing': 0,
                'latency': latency_stats([]), 'to_next_sample': latency_stats([]),
                'tick_late': latency_stats(late)}
    first, last = min(arrival), max(arrival)
    # The command for j is due when the plant takes sample j; the last one published has no
    # successor yet, so the span ends at the last sample taken.
    last = min(last, published.size - 1 - ahead)
    span = range(first, last + 1)
    on_time = sum(1 for j in span if j in arrival and arrival[j] < published[j + ahead])
    missing = sum(1 for j in span if j not in arrival)
    latency = [(arrival[j] - published[j - 1]) * 1e-9 for j in span if j in arrival]
    to_next = [(published[j + ahead] - arrival[j]) * 1e-9 for j in span if j in arrival]
    n = len(span)
    return {'samples': n, 'on_time': on_time, 'on_time_ratio': on_time / n if n else None,
            'missing': missing, 'latency': latency_stats(latency),
            'to_next_sample': latency_stats(to_next),
            'tick_late': latency_stats(late[first - 1:last + 1])}


def estimate_latency(plant: dict, controller: dict, status: dict) -> list:
    """Window end (t* for the first) to the estimate's arrival at the controller [s].

    Parameters
    ----------
    plant : dict
        See :func:`command_timing`.
    controller : dict
        ``adl_controller``'s timing: ``estimates``, each with ``maneuver_start_ns``,
        ``n_samples`` (window length), ``arrival_steady_ns``, ``k_commanded`` (commands sent
        before it arrived) and ``compute_time_s``.
    status : dict
        The controller's last status (``maneuver_start_ns``, ``t_star_s``,
        ``switch_times_s``).

    Returns
    -------
    list of dict
        Per estimate of this maneuver: ``n_samples``, ``latency_s`` (steady time from the
        plant's publication of sample n - 1 to the arrival), ``compute_time_s``,
        ``k_commanded``; the first also has ``budget_s`` = t2 - t* and ``before_t2``
        (whether it arrived before the command of the t2 sample went out).
    """
    start = status.get('maneuver_start_ns')
    rate = float(plant['sample_rate_hz'])
    published = plant['sample_steady_ns']
    switches = status.get('switch_times_s') or []
    t_star = status.get('t_star_s')
    out = []
    for i, est in enumerate(e for e in controller.get('estimates', [])
                            if e['maneuver_start_ns'] == start):
        n = est['n_samples']
        stamp = start + int(round((n - 1) * 1e9 / rate))
        j = sample_index(stamp, plant['start_ns'], rate)
        row = {'n_samples': n, 'compute_time_s': est.get('compute_time_s'),
               'k_commanded': est['k_commanded'],
               'latency_s': ((est['arrival_steady_ns'] - published[j]) * 1e-9
                             if 0 <= j < len(published) else None)}
        if i == 0 and t_star is not None and len(switches) > 1:
            k2 = int(round(switches[1] * rate))
            row['budget_s'] = switches[1] - t_star
            row['before_t2'] = est['k_commanded'] <= k2
        out.append(row)
    return out


def proc_cpu_s(pid: int, proc: Path = Path('/proc')) -> float | None:
    """User + system CPU time [s] of one process (``/proc/<pid>/stat``), None if gone."""
    try:
        text = (proc / str(pid) / 'stat').read_text()
    except OSError:
        return None
    fields = text[text.rindex(')') + 2:].split()
    # After the command: state is field 3, utime and stime fields 14 and 15 (proc(5)).
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def group_pids(pgid: int, proc: Path = Path('/proc')) -> list:
    """PIDs of the live processes in process group ``pgid``."""
    pids = []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            text = (entry / 'stat').read_text()
        except OSError:
            continue
        if int(text[text.rindex(')') + 2:].split()[2]) == pgid:
            pids.append(int(entry.name))
    return pids


def cpu_table(before: dict, after: dict, wall_s: float) -> dict:
    """``{node: {'cpu_s', 'cpu_pct'}}`` from two snapshots of :func:`proc_cpu_s` sums."""
    return {name: {'cpu_s': after[name] - before[name],
                   'cpu_pct': 100.0 * (after[name] - before[name]) / wall_s if wall_s > 0
                   else None}
            for name in before if name in after}


# ----------------------------------------------------------------------------- runs
def _hooks_class():
    from adl_slew.graph.bringup import BringupHooks

    class Hooks(BringupHooks):
        """Times and CPU snapshots at start-up, start and done; the last status.

        While the maneuver runs, the CPU is also sampled every second, so that a run that
        fails still has figures up to its last second.
        """

        def __init__(self):
            self.t_begin = time.monotonic()
            self.t_ready = self.t_done = self.t_last = None
            self.cpu_start = self.cpu_done = self.cpu_last = None
            self.pids: dict = {}
            self.monitor = None
            self.summary: dict | None = None

        @property
        def status(self) -> dict:
            return dict(self.monitor.status) if self.monitor is not None else {}

        def _cpu(self) -> dict:
            return {name: sum(proc_cpu_s(pid) or 0.0 for pid in pids)
                    for name, pids in self.pids.items()}

        def on_ready(self, processes, monitor) -> None:
            self.monitor = monitor
            self.pids = {p.name: group_pids(p.popen.pid) for p in processes}
            self.t_ready = self.t_last = time.monotonic()
            self.cpu_start = self.cpu_last = self._cpu()

        def on_spin(self, processes, monitor) -> None:
            now = time.monotonic()
            if self.t_done is None and monitor.status.get('state') == 'done':
                self.t_done, self.cpu_done = now, self._cpu()
            elif now - self.t_last >= 1.0:
                self.t_last, self.cpu_last = now, self._cpu()

        def on_maneuver_done(self, processes, monitor) -> None:
            if self.t_done is None:
                self.t_done, self.cpu_done = time.monotonic(), self._cpu()

        def on_summary(self, summary) -> None:
            self.summary = summary

    return Hooks


def run_once(variant: Variant, controller: str, seed: int) -> dict:
    """One bringup run of ``variant``; the figures of this run (see the module docstring).

    A run whose graph fails (:class:`adl_slew.graph.bringup.BringupError`, e.g. a real-time graph
    that falls behind and stalls) has ``error`` set and the figures up to the failure.
    """
    from adl_slew.graph.bringup import BringupError, build_parser, run_bringup

    args = build_parser().parse_args(['--controller', controller, '--mode', variant.mode,
                                      '--seed', str(seed), '--json'])
    hooks = _hooks_class()()
    saved = {k: os.environ.get(k) for k in (EXECUTOR_ENV, STREAM_QOS_ENV, TIMING_DIR_ENV)}
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix='adl_slew_bench_') as timing_dir:
        os.environ[EXECUTOR_ENV] = variant.executor
        os.environ[TIMING_DIR_ENV] = timing_dir
        if variant.stream_qos:
            os.environ[STREAM_QOS_ENV] = variant.stream_qos
        else:
            os.environ.pop(STREAM_QOS_ENV, None)
        error = summary_error = None
        try:
            run_bringup(args, out=io.StringIO(), hooks=hooks)
        except BringupError as exc:
            error = str(exc)
            if hooks.t_ready is None:
                raise
        except ValueError as exc:
            # The maneuver ran and every node stopped, but its metrics could not be computed
            # from the recording (e.g. real time lost samples): the timing figures stand.
            if hooks.t_done is None:
                raise
            summary_error = str(exc)
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
        timing = {}
        for name in NODE_NAMES:
            path = Path(timing_dir) / f'{name}.json'
            if path.is_file():
                timing[name] = json.loads(path.read_text())
    t_end = time.monotonic()
    if hooks.t_done is None:
        hooks.t_done, hooks.cpu_done = hooks.t_last, hooks.cpu_last
    wall = hooks.t_done - hooks.t_ready
    status = hooks.status
    rate = timing.get('plant_sim', {}).get('sample_rate_hz') or 1000.0
    simulated = (status.get('samples') or 0) / rate
    summary = hooks.summary or {}
    row = {'variant': variant.label, 'mode': variant.mode, 'executor': variant.executor,
           'stream_qos': variant.stream_qos or 'reliable:1000', 'controller': controller,
           'seed': seed, 'error': error, 'summary_error': summary_error,
           'loadavg_before': list(load_before),
           'loadavg_after': list(os.getloadavg()),
           'startup_s': hooks.t_ready - hooks.t_begin, 'maneuver_wall_s': wall,
           'simulated_s': simulated, 'total_s': t_end - hooks.t_begin,
           'cpu': cpu_table(hooks.cpu_start, hooks.cpu_done, wall),
           'flags': summary.get('flags'),
           'max_root_moment_ratio': summary.get('max_root_moment_ratio'),
           'residual_ratio': summary.get('residual_ratio')}
    if variant.mode == 'lockstep':
        row['speed_ratio'] = simulated / wall if wall > 0 else None
    if 'plant_sim' in timing:
        row['commands'] = command_timing(timing['plant_sim'])
        if variant.mode == 'realtime' and controller == 'adl' and 'adl_controller' in timing:
            row['estimates'] = estimate_latency(timing['plant_sim'], timing['adl_controller'],
                                                status)
    return row


# ----------------------------------------------------------------------------- report
def pooled(rows: list) -> dict:
    """Figures of one variant over its runs (means of ratios, pooled latencies' extremes)."""
    out = {'variant': rows[0]['variant'], 'runs': len(rows),
           'loadavg_1min': [r['loadavg_before'][0] for r in rows],
           'startup_s': [r['startup_s'] for r in rows]}
    names = list(rows[0]['cpu'])
    out['cpu_pct'] = {n: float(np.mean([r['cpu'][n]['cpu_pct'] for r in rows])) for n in names}
    out['cpu_s'] = {n: float(np.mean([r['cpu'][n]['cpu_s'] for r in rows])) for n in names}
    cmds = [r['commands'] for r in rows if 'commands' in r]
    for key in ('latency', 'to_next_sample', 'tick_late'):
        out[key] = {'p50_s': [c[key]['p50_s'] for c in cmds],
                    'p99_s': [c[key]['p99_s'] for c in cmds],
                    'min_s': min((c[key]['min_s'] for c in cmds if c[key]['min_s'] is not None),
                                 default=None),
                    'max_s': max((c[key]['max_s'] for c in cmds if c[key]['max_s'] is not None),
                                 default=None)}
    if rows[0]['mode'] == 'lockstep':
        out['speed_ratio'] = [r['speed_ratio'] for r in rows]
        out['maneuver_wall_s'] = [r['maneuver_wall_s'] for r in rows]
        return out
    samples = sum(c['samples'] for c in cmds)
    out['on_time_ratio'] = sum(c['on_time'] for c in cmds) / samples if samples else None
    out['missing'] = sum(c['missing'] for c in cmds)
    first = [r['estimates'][0] for r in rows if r.get('estimates')]
    out['estimate_latency_s'] = [e['latency_s'] for e in first]
    out['estimate_budget_s'] = [e.get('budget_s') for e in first]
    out['estimate_before_t2'] = [e.get('before_t2') for e in first]
    out['refined_latency_s'] = [e['latency_s'] for r in rows for e in r.get('estimates', [])[1:]]
    out['flags'] = [r['flags'] for r in rows]
    out['summary_errors'] = [r['summary_error'] for r in rows if r['summary_error']]
    return out


def _error_line(rows: list) -> str:
    failed = [r for r in rows if r['error']]
    return (f'  FAILED {len(failed)} of {len(rows)} run(s) (figures up to the failure): '
            + failed[0]['error'].splitlines()[0][:300]) if failed else ''


def _ms(value) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return '-'
    return f'{1e3 * value:.3f}'


def _list(values, fmt) -> str:
    return ', '.join('-' if v is None else fmt(v) for v in values) or '-'


def report(rows: list, out=sys.stdout) -> list:
    """Print the figures per variant; return the pooled ones."""
    variants = list(dict.fromkeys(r['variant'] for r in rows))
    result = []
    for label in variants:
        p = pooled([r for r in rows if r['variant'] == label])
        result.append(p)
        print(f'\n== {label} ({p["runs"]} run(s); load avg 1 min at start: '
              f'{_list(p["loadavg_1min"], lambda v: f"{v:.2f}")})', file=out)
        print(f'  start-up (processes to connected graph) [s]: '
              f'{_list(p["startup_s"], lambda v: f"{v:.1f}")}', file=out)
        if _error_line([r for r in rows if r['variant'] == label]):
            print(_error_line([r for r in rows if r['variant'] == label]), file=out)
        if 'speed_ratio' in p:
            print(f'  (c) lockstep speed [x real time]: '
                  f'{_list(p["speed_ratio"], lambda v: f"{v:.2f}")} (goal >= '
                  f'{GOAL_LOCKSTEP_SPEED_RATIO:g}); maneuver wall time [s]: '
                  f'{_list(p["maneuver_wall_s"], lambda v: f"{v:.2f}")}', file=out)
            lat, step = p['latency'], p['to_next_sample']
            print(f'      loop [ms] (two samples in flight): sample k published -> command '
                  f'k + 1 at the plant (sensor_publisher, adl_controller, 3 hops) p50 '
                  f'{_list(lat["p50_s"], _ms)}, p99 {_list(lat["p99_s"], _ms)}; plant step '
                  f'(command k + 1 -> sample k + 2 published) p50 {_list(step["p50_s"], _ms)}'
                  f', p99 {_list(step["p99_s"], _ms)}', file=out)
        else:
            ratio = p['on_time_ratio']
            print(f'  (a) commands before the next sample: '
                  f'{"-" if ratio is None else f"{100 * ratio:.2f} %"} (goal >= '
                  f'{100 * GOAL_ON_TIME_RATIO:g} %), missing {p["missing"]}', file=out)
            lat = p['latency']
            print(f'      sample-to-command latency [ms]: p50 {_list(lat["p50_s"], _ms)}; p99 '
                  f'{_list(lat["p99_s"], _ms)} (goal < {_ms(GOAL_LATENCY_P99_S)}); max '
                  f'{_ms(lat["max_s"])}', file=out)
            slack = p['to_next_sample']
            print(f'      slack (command arrival -> next sample) [ms]: p50 '
                  f'{_list(slack["p50_s"], _ms)}; min {_ms(slack["min_s"])}', file=out)
            tick = p['tick_late']
            print(f'      plant timer late [ms]: p50 {_list(tick["p50_s"], _ms)}; p99 '
                  f'{_list(tick["p99_s"], _ms)}; max {_ms(tick["max_s"])}', file=out)
            if p['estimate_latency_s']:
                print(f'  (b) t* -> estimate applied [ms]: {_list(p["estimate_latency_s"], _ms)}'
                      f' (goal <= {_ms(GOAL_ESTIMATE_LATENCY_S)}); budget t2 - t* [ms]: '
                      f'{_list(p["estimate_budget_s"], _ms)}; before t2: '
                      f'{p["estimate_before_t2"]}; refinements [ms]: '
                      f'{_list(p["refined_latency_s"], _ms)}', file=out)
            print(f'      flags: {p["flags"]}'
                  + (f'; no metrics: {p["summary_errors"]}' if p['summary_errors'] else ''),
                  file=out)
        cpu = ', '.join(f'{n} {p["cpu_s"][n]:.2f} s {p["cpu_pct"][n]:.0f} %' for n in p['cpu_pct'])
        print(f'  (d) CPU over the maneuver (s, % of one core): {cpu}', file=out)
    return result


def measure_floor(chosen: list) -> list:
    """The transport floor (:func:`adl_slew.graph.bench_floor.measure`) in each mode of
    ``chosen``."""
    from adl_slew.graph.bench_floor import measure
    from adl_slew.graph.bringup import ros_environment

    out = []
    for mode in dict.fromkeys(v.mode for v in chosen):
        sys.stderr.write(f'adl-slew bench: transport floor, {mode}\n')
        row = measure(mode, env=ros_environment())
        row['load_avg_1min'] = os.getloadavg()[0]
        out.append(row)
    return out


def report_floor(floor: list, rows: list, out=sys.stdout) -> None:
    """Print the floor beside the testbed's figures of the same mode (default variant)."""
    for row in floor:
        mine = [r for r in rows if r.get('mode') == row['mode']
                and r.get('variant', '').endswith('events reliable:1000')]
        lat = row.get('latency_s') or {}
        print(f'\n== transport floor, {row["mode"]} (bare rclpy relays, 3 hops, passive '
              f'readers as in the testbed; load avg {row["load_avg_1min"]:.2f}): '
              f'{row["answered"]} of {row["samples"]} answered')
        print(f'  loop latency [ms]: p50 {_ms(lat.get("p50"))}; p99 {_ms(lat.get("p99"))}; '
              f'max {_ms(lat.get("max"))}')
        if row['mode'] == 'realtime':
            print(f'  answers before the next sample: {100 * row["on_time_ratio"]:.2f} %')
            ratios = [r['commands']['on_time_ratio'] for r in mine
                      if (r.get('commands') or {}).get('on_time_ratio') is not None]
            if ratios:
                print(f'  testbed: {100 * np.mean(ratios):.2f} % on time')
        else:
            print(f'  lockstep speed [x real time]: {row["speed_ratio"]:.2f}')
            speeds = [r['speed_ratio'] for r in mine if r.get('speed_ratio')]
            if speeds:
                print(f'  testbed / floor speed: {np.mean(speeds) / row["speed_ratio"]:.2f}')


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog='adl-slew bench', description=__doc__.splitlines()[0])
    parser.add_argument('--runs', type=int, default=1,
                        help='runs per variant (default 1; each takes ~15-30 s)')
    parser.add_argument('--controller', choices=CONTROLLERS, default='adl')
    parser.add_argument('--seed', type=int, default=0, help='sensor noise seed')
    parser.add_argument('--mode', choices=MODES + ('both',), default='both',
                        help='which of the default pair to run')
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='executor of the default pair (events = EventsExecutor)')
    parser.add_argument('--stream-qos', default='',
                        help='QoS of the 1 kHz streams of the default pair, RELIABILITY:DEPTH '
                        '(reliable or best_effort; default: the contract, reliable:1000)')
    parser.add_argument('--compare', action='store_true',
                        help='also run the executor and QoS variants ('
                        + '; '.join(v.label for v in COMPARE) + ')')
    parser.add_argument('--floor', action='store_true',
                        help='also measure the transport floor: bare rclpy relays in the '
                        "testbed's topology (adl_slew.graph.bench_floor), for the ratios")
    parser.add_argument('--json', action='store_true', help='print the runs as JSON')
    return parser


def variants_of(args) -> list:
    """The variants ``args`` asks for, in order, without repeats."""
    modes = MODES if args.mode == 'both' else (args.mode,)
    chosen = [Variant(m, args.executor, args.stream_qos) for m in modes]
    if args.compare:
        chosen += [v for v in COMPARE if v not in chosen]
    return chosen


def main(argv=None) -> int:
    """Entry point of ``adl-slew bench`` (``argv`` without the word ``bench``)."""
    args = build_parser().parse_args(argv)
    try:
        if not 1 <= args.runs <= 100:
            raise ValueError(f'--runs = {args.runs} is not allowed; allowed range [1, 100]')
        if args.seed < 0:
            raise ValueError(f'--seed = {args.seed} is not allowed; allowed range [0, inf)')
        chosen = variants_of(args)
    except ValueError as exc:
        print(f'adl-slew bench: error: {exc}', file=sys.stderr)
        return 2
    from adl_slew.graph.bringup import BringupError, _Interrupted

    rows, failures = [], []
    t0 = time.monotonic()
    for variant in chosen:
        for i in range(args.runs):
            sys.stderr.write(f'adl-slew bench: {variant.label}, run {i + 1}/{args.runs}\n')
            try:
                row = run_once(variant, args.controller, args.seed)
                rows.append(row)
                if row['error']:
                    print(f'adl-slew bench: {variant.label}: {row["error"]}', file=sys.stderr)
                    failures.append({'variant': variant.label, 'error': row['error'],
                                     'partial': True})
            except BringupError as exc:
                failures.append({'variant': variant.label, 'error': str(exc)})
                print(f'adl-slew bench: {variant.label}: {exc}', file=sys.stderr)
            except (KeyboardInterrupt, _Interrupted):
                print('adl-slew bench: interrupted; all nodes stopped', file=sys.stderr)
                return 130
    floor = measure_floor(chosen) if args.floor else []
    elapsed = time.monotonic() - t0
    if args.json:
        print(json.dumps({'runs': rows, 'failures': failures, 'elapsed_s': elapsed,
                          'cpu_count': os.cpu_count(), 'floor': floor}))
    else:
        print(f'adl-slew bench: {args.controller}, seed {args.seed}, {len(rows)} run(s) in '
              f'{elapsed:.0f} s on {os.cpu_count()} cores')
        report(rows)
        report_floor(floor, rows)
        for fail in failures:
            if not fail.get('partial'):
                print(f'\nFAILED {fail["variant"]}: {fail["error"]}')
    return 1 if failures else 0


if __name__ == '__main__':
    sys.exit(main())
