"""``adl-slew bench``: its statistics on synthetic timing records with known answers, its
parsing and refusals, the node-side switches, and one short lockstep run through the graph
(figures printed there are not asserted: no timed assertions)."""
import os
import subprocess
import sys

import pytest

pytest.importorskip('rclpy')

from adl_slew.graph import bench  # noqa: E402
from adl_slew.nodes import base  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

MS = 1_000_000  # ns


def plant_record(published_ms, commands, start_ns=5 * 10 ** 9, rate_hz=1000.0):
    """A plant timing record: sample k published at published_ms[k]; commands (k, at ms)."""
    return {'start_ns': start_ns, 'sample_rate_hz': rate_hz,
            'sample_steady_ns': [int(t * MS) for t in published_ms],
            'commands_stamp_steady_ns': [[start_ns + k * MS, int(t * MS)] for k, t in commands]}


def test_command_timing_counts_on_time_late_and_missing_commands():
    # Samples every 1 ms; commands for 1..5: 1 and 2 early, 3 after sample 3 went out,
    # 4 missing, 5 early; a command for sample 0 (before anything) is ignored.
    published = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    commands = [(0, 0.0), (1, 0.3), (2, 1.5), (3, 3.2), (5, 4.9)]
    out = bench.command_timing(plant_record(published, commands))
    assert out['samples'] == 5          # samples 1..5
    assert out['on_time'] == 3          # 1, 2, 5
    assert out['missing'] == 1          # 4
    assert out['on_time_ratio'] == pytest.approx(0.6)
    lat = out['latency']                # arrival - publication of the sample before
    assert lat['n'] == 4
    assert lat['min_s'] == pytest.approx(0.3e-3)
    assert lat['max_s'] == pytest.approx(1.2e-3)
    assert lat['p50_s'] == pytest.approx(0.7e-3)   # median of 0.3, 0.5, 1.2, 0.9
    slack = out['to_next_sample']
    assert slack['min_s'] == pytest.approx(-0.2e-3)  # sample 3: 0.2 ms late
    assert out['tick_late']['max_s'] == pytest.approx(0.0, abs=1e-12)


def test_command_timing_uses_the_first_arrival_and_the_plant_start_stamp():
    published = [10.0, 11.0, 12.5, 13.0]  # sample 2 published 0.5 ms late
    commands = [(1, 10.4), (1, 10.9), (2, 12.0), (3, 12.8)]
    out = bench.command_timing(plant_record(published, commands, start_ns=123))
    assert out['samples'] == 3 and out['on_time'] == 3 and out['missing'] == 0
    assert out["latency"]["min_s"] == pytest.approx(0.3e-3)  # sample 3: 12.8 - 12.5
    assert out['tick_late']['max_s'] == pytest.approx(0.5e-3)


def test_command_timing_in_lockstep_looks_one_sample_ahead():
    # Lockstep: sample k + 1 goes out when the command for k arrives (0.1 ms later).
    commands = [(k, k + 0.9) for k in range(1, 6)]
    published = [0.0] + [k + 1.0 for k in range(6)]   # sample k + 1 at k + 1.0 ms
    record = dict(plant_record(published, commands), mode='lockstep')
    out = bench.command_timing(record)
    assert out['samples'] == 5 and out['on_time_ratio'] == 1.0
    assert out['to_next_sample']['p50_s'] == pytest.approx(0.1e-3)
    assert out['latency']['p50_s'] == pytest.approx(1.9e-3)   # sample k - 1 -> command k


def test_command_timing_without_commands():
    out = bench.command_timing(plant_record([0.0, 1.0], []))
    assert out['samples'] == 0 and out['on_time_ratio'] is None
    assert out['latency']['n'] == 0 and out['latency']['p99_s'] is None


def test_estimate_latency_against_the_t2_budget():
    start = 5 * 10 ** 9
    plant = plant_record([float(k) for k in range(300)], [], start_ns=start)
    # The controller's maneuver starts at plant sample 10; t* at its sample 100 (window of
    # 101 samples ends at plant sample 110, published at 110 ms), t2 at 0.106 s.
    ctrl_start = start + 10 * MS
    status = {'maneuver_start_ns': ctrl_start, 't_star_s': 0.100,
              'switch_times_s': [0.0, 0.106, 0.2]}
    controller = {'estimates': [
        {'maneuver_start_ns': ctrl_start - 1, 'n_samples': 5, 'arrival_steady_ns': 0,
         'k_commanded': 0, 'compute_time_s': 0.0},           # an earlier maneuver: skipped
        {'maneuver_start_ns': ctrl_start, 'n_samples': 101,
         'arrival_steady_ns': int(111.5 * MS), 'k_commanded': 102, 'compute_time_s': 1e-3},
        {'maneuver_start_ns': ctrl_start, 'n_samples': 201,
         'arrival_steady_ns': int(215.0 * MS), 'k_commanded': 205, 'compute_time_s': 2e-3}]}
    rows = bench.estimate_latency(plant, controller, status)
    assert [r['n_samples'] for r in rows] == [101, 201]
    assert rows[0]['latency_s'] == pytest.approx(1.5e-3)
    assert rows[0]['budget_s'] == pytest.approx(0.006)
    assert rows[0]['before_t2'] is True
    assert rows[1]['latency_s'] == pytest.approx(5e-3)
    assert 'budget_s' not in rows[1]
    status['switch_times_s'] = [0.0, 0.101]
    assert bench.estimate_latency(plant, controller, status)[0]['before_t2'] is False


def test_latency_stats_known_values():
    out = bench.latency_stats([0.001 * k for k in range(1, 101)])
    assert out['n'] == 100
    assert out['p50_s'] == pytest.approx(0.0505)
    assert out['p99_s'] == pytest.approx(0.09901)
    assert out['max_s'] == pytest.approx(0.1) and out['min_s'] == pytest.approx(0.001)


def test_cpu_of_this_process_and_its_group(tmp_path):
    pid = os.getpid()
    before = bench.proc_cpu_s(pid)
    sum(i * i for i in range(300_000))
    after = bench.proc_cpu_s(pid)
    assert before is not None and after >= before
    assert pid in bench.group_pids(os.getpgid(pid))
    assert bench.proc_cpu_s(2 ** 22 + 12345) is None   # above pid_max: never a process
    # A fake /proc: utime 150 and stime 50 ticks.
    ticks = os.sysconf('SC_CLK_TCK')
    (tmp_path / '42').mkdir()
    (tmp_path / '42' / 'stat').write_text(
        '42 (a (b) c) S 1 42 42 0 -1 0 0 0 0 0 150 50 0 0 20 0 1 0 0 0 0\n')
    assert bench.proc_cpu_s(42, tmp_path) == pytest.approx(200 / ticks)
    assert bench.group_pids(42, tmp_path) == [42]
    table = bench.cpu_table({'a': 1.0}, {'a': 1.5}, 2.0)
    assert table == {'a': {'cpu_s': 0.5, 'cpu_pct': 25.0}}


def test_variants_and_refusals():
    assert bench.Variant('lockstep').label == 'lockstep events reliable:1000'
    with pytest.raises(ValueError, match="mode = 'fast'"):
        bench.Variant('fast')
    with pytest.raises(ValueError, match="executor = 'multi'"):
        bench.Variant('realtime', 'multi')
    with pytest.raises(ValueError, match=r"--stream-qos = 'best_effort:0'.*\[1, 100000\]"):
        bench.Variant('realtime', stream_qos='best_effort:0')
    args = bench.build_parser().parse_args(['--compare', '--mode', 'realtime'])
    chosen = bench.variants_of(args)
    assert chosen[0] == bench.Variant('realtime')
    assert len(chosen) == len(set(chosen)) == 1 + len(bench.COMPARE)


@pytest.mark.parametrize('argv, text', [(['--runs', '0'], '--runs = 0'),
                                        (['--seed', '-1'], '--seed = -1'),
                                        (['--stream-qos', 'fast:10'], "'fast:10'")])
def test_bad_input_exits_2_naming_the_option(argv, text, capsys):
    assert bench.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith('adl-slew bench: error:') and text in err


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


def test_one_lockstep_run_through_the_graph(monkeypatch):
    """A short bang-bang run in lockstep: every figure present; the lockstep invariants."""
    monkeypatch.setenv('ROS_DOMAIN_ID', str(DOMAIN_ID))
    row = bench.run_once(bench.Variant('lockstep'), 'bang_bang', 0)
    assert row['error'] is None, row['error']
    assert set(row['cpu']) == set(bench.NODE_NAMES)
    assert all(v['cpu_s'] >= 0 for v in row['cpu'].values())
    assert row['speed_ratio'] > 0 and row['startup_s'] > 0
    cmds = row['commands']
    assert cmds['samples'] == round(row['simulated_s'] * 1000) - 1
    # Lockstep: the plant publishes sample k + 2 only once the command for k + 1 is in.
    assert cmds['missing'] == 0 and cmds['on_time_ratio'] == 1.0
    assert cmds['to_next_sample']['min_s'] > 0
    assert os.environ.get(base.TIMING_DIR_ENV) is None   # restored


def test_the_transport_floor_answers_every_sample_in_lockstep():
    from adl_slew.graph import bench_floor
    from adl_slew.graph.bringup import ros_environment

    row = bench_floor.measure('lockstep', samples=300, env=ros_environment(domain_id=DOMAIN_ID))
    assert row['answered'] == 300
    assert row['speed_ratio'] > 0 and row['latency_s']['p50'] > 0
    assert row['latency_s']['p50'] <= row['latency_s']['p99'] <= row['latency_s']['max']


def test_the_floor_driver_refuses_a_bad_command_line():
    done = subprocess.run([sys.executable, '-m', 'adl_slew.graph.bench_floor', 'drive', 'fast',
                           '1', '1'], capture_output=True, text=True)
    assert done.returncode == 2 and 'usage' in done.stderr
