"""``adl-slew bench``: its figures on small synthetic records with known answers, its options
and refusals, the node-side benchmark switches, and one short lockstep run through the graph
(figures printed there are not asserted: no timed assertions)."""
import os
import subprocess
import sys

import pytest
import yaml

pytest.importorskip('rclpy')

from adl_slew.graph import bench  # noqa: E402
from adl_slew.nodes import base  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

MS = 1_000_000  # ns
ORIGIN = 10 * 10 ** 9  # the driver's sample 0 [ns]
RATE = 1000.0


def event(first, arrival, late=None, refused=None):
    """A driver/plan_events record, stamped at its arrival sample as plant_sim stamps it."""
    late = max(0, arrival - first) if late is None else late
    return {'first_sample': first, 'arrival_sample': arrival, 'late_samples': late,
            'refused': refused, 'stamp_ns': None if arrival is None else ORIGIN + arrival * MS}


def plan(maneuver_start_sample, points):
    """A recorded torque_plan: stamp at the maneuver's sample 0, points [(sample, torque)]
    relative to it."""
    return {'stamp_ns': ORIGIN + maneuver_start_sample * MS,
            'points': [[k * MS, t] for k, t in points]}


def test_percentiles_known_values():
    out = bench.percentiles(list(range(1, 101)))
    assert out['n'] == 100 and out['min'] == 1 and out['max'] == 100
    assert out['p50'] == pytest.approx(50.5)
    assert out['p1'] == pytest.approx(1.99)
    assert bench.percentiles([None]) == {'n': 0, 'p50': None, 'p1': None, 'min': None,
                                         'max': None}


def test_lead_times_count_late_and_refused_revisions():
    events = [event(20, 5), event(30, 28), event(40, 43), event(50, 50),
              event(None, 60, 0, 'plan point 0: torque = nan is not finite')]
    out = bench.lead_times(events, RATE)
    assert out['revisions'] == 5 and out['refused'] == 1
    assert out['late'] == 1 and out['late_samples'] == 3 and out['late_first_samples'] == [40]
    lead = out['lead_ms']     # 15, 2, -3, 0 ms
    assert lead['n'] == 4 and lead['min'] == pytest.approx(-3.0)
    assert lead['p50'] == pytest.approx(1.0)
    assert lead['max'] == pytest.approx(15.0)


def test_plan_on_the_driver_grid():
    assert bench.driver_origin_ns([event(20, 7)], RATE) == ORIGIN
    assert bench.driver_origin_ns([event(None, None, 0, 'x'), event(20, 7)], RATE) == ORIGIN
    assert bench.driver_origin_ns([event(None, None, 0, 'x')], RATE) is None
    grid = bench.plan_on_driver_grid(plan(3, [(2, 1.0), (7, 0.0)]), ORIGIN, RATE)
    assert grid.samples == (5, 10) and grid.torque_n_m == (1.0, 0.0)


# The driver's grid: the maneuver starts at driver sample 3; plan A (maneuver samples 2, 7,
# 12 -> driver 5, 10, 15) +1, -1, 0; revision B from driver sample 12 (0.5, then 0 from 14)
# arrives when sample 13 is next: one sample late.
PLANS = [plan(3, [(2, 1.0), (7, -1.0), (12, 0.0)]), plan(3, [(9, 0.5), (11, 0.0)])]
EVENTS = [event(5, 1), event(12, 13)]
APPLIED = [0.0] * 5 + [1.0] * 5 + [-1.0] * 3 + [0.5] + [0.0] * 6   # driver samples 0..19


def truth(torques, first=0):
    return [ORIGIN + (first + k) * MS for k in range(len(torques))], torques


def test_plan_execution_of_a_driver_that_follows_the_contract():
    out = bench.plan_execution(PLANS, EVENTS, *truth(APPLIED), RATE)
    assert out['samples'] == 20 and out['unmatched'] == 0
    assert out['mismatched'] == 0             # the driver replayed = the ground truth
    assert out['switches'] == 4               # planned: 5, 10, 12 (B in time), 14
    assert out['switches_on_plan'] == 3       # 12 was late: applied from 13
    assert out['off_plan_samples'] == 1       # sample 12
    assert out['off_plan_in_time'] == 0       # ... inside B's late window [12, 13)


def test_plan_execution_finds_a_switch_off_its_planned_sample():
    wrong = list(APPLIED)
    wrong[10] = 1.0                           # the switch at 10 happened at 11
    out = bench.plan_execution(PLANS, EVENTS, *truth(wrong), RATE)
    assert out['mismatched'] == 1 and out['off_plan_in_time'] == 1
    assert out['switches_on_plan'] == 2


def test_plan_execution_from_a_recording_that_starts_late_and_without_events():
    out = bench.plan_execution(PLANS, EVENTS, *truth(APPLIED[4:], first=4), RATE)
    assert out['samples'] == 16 and out['mismatched'] == 0 and out['off_plan_in_time'] == 0
    # An event whose plan was not recorded is counted, not paired with another plan.
    out = bench.plan_execution(PLANS[:1], EVENTS, *truth(APPLIED), RATE)
    assert out['unmatched'] == 1
    assert bench.plan_execution(PLANS, [], *truth(APPLIED), RATE)['mismatched'] is None


def test_driver_clock_share_within_half_a_millisecond():
    t0 = 5 * MS
    offsets_ms = [0.0, 0.1, 0.6, 0.2, 2.0, 0.5]
    plant = {'sample_rate_hz': RATE, 't0_steady_ns': t0,
             'sample_steady_ns': [int(t0 + k * MS + o * MS) for k, o in enumerate(offsets_ms)]}
    out = bench.driver_clock(plant)
    assert out['samples'] == 6 and out['within'] == 4
    assert out['within_ratio'] == pytest.approx(4 / 6)
    assert out['offset_ms']['max'] == pytest.approx(2.0)
    part = bench.driver_clock(plant, first=2, count=3)     # samples 2, 3, 4
    assert part['samples'] == 3 and part['within'] == 1
    assert bench.driver_clock({'sample_rate_hz': RATE})['within_ratio'] is None


def test_packet_clock_is_the_timer_lateness_against_the_newest_sample():
    t0 = 5 * MS
    # Packets of samples 0-4 (ready 0.2 ms after sample 4's tick), 5-9 (on time), 10-14
    # (3 ms late): each packet's samples go out 0.05 ms apart from then on.
    wakes = {4: 0.2, 9: 0.0, 14: 3.0}
    times = []
    for last, late in wakes.items():
        wake = t0 + last * MS + late * MS
        times += [int(wake + j * 0.05 * MS) for j in range(5)]
    plant = {'sample_rate_hz': RATE, 't0_steady_ns': t0, 'sample_steady_ns': times,
             'packet_newest': list(wakes),
             'packet_ready_ns': [int(t0 + k * MS + late * MS) for k, late in wakes.items()]}
    out = bench.packet_clock(plant)
    assert out['packets'] == 3 and out['within'] == 2
    assert out['late_ms']['max'] == pytest.approx(3.0)
    assert out['late_ms']['p50'] == pytest.approx(0.2)
    # The per-sample publication delay holds the packet period (sample 0 goes out 4.2 ms
    # after its tick): the two figures differ by design.
    assert bench.driver_clock(plant)['offset_ms']['max'] > 4.0
    part = bench.packet_clock(plant, first=5, count=5)
    assert part['packets'] == 1 and part['within'] == 1
    assert bench.packet_clock({'sample_rate_hz': RATE})['within_ratio'] is None


def test_maneuver_samples_and_speed():
    plant = {'sample_rate_hz': RATE, 'start_ns': ORIGIN}
    status = {'maneuver_start_ns': ORIGIN + 17 * MS, 'samples': 5500}
    assert bench.maneuver_samples(plant, status) == (17, 5500)
    assert bench.maneuver_samples(plant, {}) == (0, None)
    assert bench.speed_ratio(5.5, 1.1) == pytest.approx(5.0)
    assert bench.speed_ratio(None, 1.0) is None and bench.speed_ratio(1.0, 0.0) is None


def test_estimate_margins_in_window_order_against_n_plus_l():
    start = ORIGIN + 17 * MS
    timing = {'estimates': [
        {'maneuver_start_ns': start, 'n_samples': 171, 'k_observed': 190,
         'compute_time_s': 0.002},
        {'maneuver_start_ns': start, 'n_samples': 71, 'k_observed': 80, 'compute_time_s': None},
        {'maneuver_start_ns': ORIGIN, 'n_samples': 71, 'k_observed': 0},   # another maneuver
        {'maneuver_start_ns': start, 'n_samples': 521, 'k_observed': 536,
         'compute_time_s': 0.01}]}
    got = bench.estimate_margins(timing, {'maneuver_start_ns': start}, [15, 15, 100])
    assert [(e['window'], e['n'], e['margin']) for e in got] == [
        ('initial', 71, 6), ('refined_1', 171, -4), ('refined_2', 521, 85)]
    assert got[0]['compute_ms'] is None and got[1]['compute_ms'] == pytest.approx(2.0)
    assert bench.estimate_margins(timing, {}, [15]) == []
    assert bench.estimate_margins({}, {'maneuver_start_ns': start}, [15]) == []


def test_each_real_time_run_beside_its_lockstep_run():
    def row(mode, condition, scale, seed, peak, residual, flags=(), error=None):
        return {'mode': mode, 'condition': condition, 'ei_scale': scale, 'seed': seed,
                'max_root_moment_ratio': peak, 'residual_ratio': residual,
                'flags': list(flags), 'error': error}
    rows = bench.beside_lockstep([
        row('lockstep', 'idle', 1.0, 0, 0.95, 0.02),
        row('lockstep', 'idle', 1.0, 1, 0.90, 0.01),
        row('realtime', 'idle', 1.0, 0, 0.97, 0.03),
        row('realtime', 'idle', 1.0, 1, 0.85, 0.01, ['fallback_model']),
        row('realtime', 'busy', 1.0, 0, None, None, error='RunTimeout: x'),
        row('realtime', 'idle', 1.4, 0, 0.9, 0.0)])
    assert rows[2]['max_ratio_diff'] == pytest.approx(0.02)
    assert rows[2]['residual_ratio_diff'] == pytest.approx(0.01)
    assert rows[3]['max_ratio_diff'] == pytest.approx(-0.05)
    assert rows[4]['max_ratio_diff'] is None
    assert rows[5]['lockstep_max_ratio'] is None and rows[5]['max_ratio_diff'] is None
    summary = {(s['mode'], s['condition']): s for s in bench.condition_summary(rows)}
    idle = summary[('realtime', 'idle')]
    assert idle['runs'] == 3 and idle['max_ratio'] == pytest.approx(0.97)
    assert idle['max_ratio_diff'] == pytest.approx(0.05)      # worst |difference|
    assert idle['fallback_model'] == 1 and idle['errors'] == 0
    assert summary[('realtime', 'busy')]['errors'] == 1
    assert summary[('realtime', 'busy')]['max_ratio'] is None


def test_runs_options_and_refusals(tmp_path):
    assert bench.plan_runs((1.0,), (0, 1), ('idle', 'loss')) == [
        ('lockstep', 1.0, 0, 'idle'), ('realtime', 1.0, 0, 'idle'),
        ('realtime', 1.0, 0, 'loss'), ('lockstep', 1.0, 1, 'idle'),
        ('realtime', 1.0, 1, 'idle'), ('realtime', 1.0, 1, 'loss')]
    args = bench.build_parser().parse_args([])
    assert bench.options(args) == (bench.SCALES, (0, 1, 2), bench.CONDITIONS)
    args = bench.build_parser().parse_args(['--scales', '1.0', '--seeds', '1', '--busy'])
    assert bench.options(args) == ((1.0,), (0,), ('busy',))
    document = yaml.safe_load(bench.loss_params(tmp_path).read_text())
    assert document['/**/plant_sim']['ros__parameters']['fault_drop_ratio'] == bench.LOSS_RATIO


def test_the_plant_options_reach_every_bringup(monkeypatch):
    """``--plant-*`` (but EI, which ``--scales`` sets) go to every run's bringup, and only
    the ones that change something."""
    from adl_slew import command
    from adl_slew.graph import bringup

    args = bench.build_parser().parse_args(['--plant-hub-inertia-scale', '0.9',
                                            '--plant-damping-ratio', '0.01',
                                            '--plant-beam-mass-scale', '1'])
    plant = bench.plant_options(args)
    assert plant == {'hub_inertia_scale': 0.9, 'damping_ratio': 0.01}
    assert command.plant_argv(plant) == ['--plant-hub-inertia-scale', '0.9',
                                         '--plant-damping-ratio', '0.01']
    assert bench.plant_options(bench.build_parser().parse_args([])) == {}
    seen = []

    def fake(parsed, **_):
        seen.append(parsed)
        raise ValueError('stopped here')
    monkeypatch.setattr(bringup, 'run_bringup', fake)
    row = bench.run_once('lockstep', 1.2, 0, plant=plant)
    assert row['error'] == 'ValueError: stopped here' and row['plant'] == plant
    assert (seen[0].plant_ei_scale, seen[0].plant_hub_inertia_scale,
            seen[0].plant_damping_ratio, seen[0].plant_beam_mass_scale) == (1.2, 0.9, 0.01, 1.0)


@pytest.mark.parametrize('argv, text', [(['--scales', '0'], "--scales = '0'"),
                                        (['--scales', '1,x'], "--scales = '1,x'"),
                                        (['--seeds', '0'], '--seeds = 0'),
                                        (['--conditions', 'idle,hot'], '--conditions'),
                                        (['--timeout-s', '0'], '--timeout-s = 0.0'),
                                        (['--listen-s', '0.2'], '--listen-s = 0.2'),
                                        (['--plant-hub-inertia-scale', '0'],
                                         'plant_hub_inertia_scale = 0.0 is out of range'),
                                        (['--plant-damping-ratio', '0.7'],
                                         'plant.damping_ratio = 0.7 is out of range')])
def test_bad_input_exits_2_naming_the_option(argv, text, capsys):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith('adl-slew bench: error:') and text in err
    assert len(err.strip().splitlines()) == 1


def test_the_busy_core_runs_only_inside():
    with bench.busy_core() as proc:
        assert proc.poll() is None
    assert proc.poll() is not None
    with bench.busy_core(False) as none:
        assert none is None


def test_node_switches():
    from rclpy.qos import ReliabilityPolicy

    assert base.stream_qos('') is None
    assert base.stream_qos('best_effort:10') == (ReliabilityPolicy.BEST_EFFORT, 10)
    assert base.stream_qos('reliable:1000') == (ReliabilityPolicy.RELIABLE, 1000)
    for bad in ('reliable', 'reliable:x', 'lossy:5', 'reliable:100001'):
        with pytest.raises(ValueError, match=base.STREAM_QOS_ENV):
            base.stream_qos(bad)
    with pytest.raises(ValueError, match="ADL_SLEW_EXECUTOR = 'multi'"):
        base.make_executor('multi')


def test_a_node_with_a_bad_executor_exits_2_naming_it():
    from adl_slew.graph.bringup import ros_environment

    env = ros_environment(domain_id=DOMAIN_ID)
    env[base.EXECUTOR_ENV] = 'multi'
    done = subprocess.run([sys.executable, '-m', 'adl_slew.nodes.sensor_publisher'], env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert "ADL_SLEW_EXECUTOR = 'multi' is not allowed" in done.stderr + done.stdout


def test_the_floor_driver_refuses_a_bad_command_line():
    done = subprocess.run([sys.executable, '-m', 'adl_slew.graph.bench_floor', 'drive', 'fast',
                           '1', '1'], capture_output=True, text=True)
    assert done.returncode == 2 and 'usage' in done.stderr


def test_one_lockstep_run_through_the_graph(monkeypatch):
    """A bang-bang run in lockstep: every figure present; the driver executed the plans."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN_ID))
    row = bench.run_once('lockstep', 1.0, 0, controller='bang_bang', timeout_s=600.0)
    assert row['error'] is None, row['error']
    assert row['speed_ratio'] > 0 and row['startup_s'] > 0
    # The start-up is the listen for another rig, then the nodes' own part.
    assert row['listen_s'] > 0 and row['nodes_startup_s'] > 0
    assert row['listen_s'] + row['nodes_startup_s'] == pytest.approx(row['startup_s'])
    assert row['plan_events']['revisions'] >= 1 and row['plan_events']['refused'] == 0
    execution = row['execution']
    assert execution['samples'] >= round(row['simulated_s'] * 1000)
    assert execution['unmatched'] == 0 and execution['mismatched'] == 0
    assert execution['off_plan_in_time'] == 0 and execution['switches'] >= 2
    assert 'driver_clock' not in row       # real time only
    assert os.environ.get(base.TIMING_DIR_ENV) is None   # restored
