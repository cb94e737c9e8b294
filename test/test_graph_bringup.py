"""The real node processes in lockstep, through ``adl-slew bringup``: bang_bang, dl and adl
equal the offline simulation of the same scenario and seed; the MCAP they record reads with
rosbags and mcap; a failing node is named; Ctrl-C, SIGTERM or a killed bringup leave no
process behind. Each test session runs on its own DDS domain."""
import functools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('mcap_ros2')
rosbag2 = pytest.importorskip('rosbags.rosbag2')

from adl_slew.graph import bringup  # noqa: E402
from adl_slew.graph.bringup import node_pids, ros_environment  # noqa: E402
from adl_slew.core.params import load_config  # noqa: E402
from adl_slew.core.simulate import simulate  # noqa: E402
from adl_slew.recording.mcap_files import read_recording  # noqa: E402
from adl_slew.graph.outcome import LIMIT_EXCEEDED, outcome  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

ENV = ros_environment(domain_id=DOMAIN_ID)
CFG = load_config()
SEED = 3
CONTROLLERS = ('bang_bang', 'dl', 'adl')
RUN_TIMEOUT_S = 600


def bringup_cmd(*args) -> list:
    return [sys.executable, '-m', 'adl_slew.graph.bringup', *args]


def node_processes() -> list:
    """PIDs of this session's node processes (by their DDS domain and command line)."""
    return node_pids(DOMAIN_ID)


def wait_for(condition, timeout_s: float, what: str):
    deadline = time.monotonic() + timeout_s
    while not condition():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        time.sleep(0.05)


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """One lockstep bringup per controller, recorded: {name: (completed process, mcap)}."""
    out = {}
    for name in CONTROLLERS:
        path = tmp_path_factory.mktemp(name) / f'{name}.mcap'
        done = subprocess.run(bringup_cmd('--controller', name, '--seed', str(SEED), '--json',
                                          '--record', str(path)),
                              env=ENV, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
        out[name] = (done, path)
    return out


@pytest.fixture(scope='module')
def offline():
    return {name: simulate(CFG, name, seed=SEED) for name in CONTROLLERS}


def same(value, ref) -> bool:
    """Equal, floats to 1e-12 (JSON and a different summation order may differ in ulps)."""
    if isinstance(ref, float):
        return isinstance(value, float) and value == pytest.approx(ref, rel=1e-12, abs=1e-12)
    if isinstance(ref, (list, tuple)):
        return len(value) == len(ref) and all(same(v, r) for v, r in zip(value, ref))
    return value == ref


@functools.lru_cache(maxsize=None)
def offline_summary(name: str) -> dict:
    return simulate(CFG, name, seed=SEED).summary()


def expected_status(ref: dict) -> int:
    """The exit status a lockstep run must end with: the offline run's outcome (its limit
    and its flags, ``limit_unverified`` included, decide; the graph's equal them), and
    nothing else disturbs a lockstep run on an idle graph."""
    return outcome(ref).status


def summary_of(runs, name) -> dict:
    done, _ = runs[name]
    assert done.returncode == expected_status(offline_summary(name)), done.stderr
    return json.loads(done.stdout)


def test_exit_status_tells_an_exceeded_limit(runs, offline):
    # Both statuses occur in this set, so the check can fail either way.
    statuses = {name: expected_status(offline[name].summary()) for name in CONTROLLERS}
    assert statuses['bang_bang'] == LIMIT_EXCEEDED and statuses['adl'] == 0
    for name in CONTROLLERS:
        done, _ = runs[name]
        assert done.returncode == statuses[name], done.stderr
        if statuses[name]:
            assert 'limit exceeded (exit status 3)' in done.stderr
            assert 'x the allowable level' in done.stderr
        else:
            assert 'exit status' not in done.stderr


@pytest.mark.parametrize('name', CONTROLLERS)
def test_bringup_prints_the_offline_summary(runs, offline, name):
    graph = summary_of(runs, name)
    ref = offline[name].summary()
    assert set(graph) == set(ref) | {'wall_time_s'}
    # Decisions are identical, sample for sample.
    for key in ('switch_times_s', 'flags', 't_star_s', 'controller', 'estimator', 'seed',
                'maneuver_time_s', 'dl_ratio', 'a3_ratio'):
        assert same(graph[key], ref[key]), (key, graph[key], ref[key])
    # Moments within 1 % (the per-sample plant and the chunked one differ by rounding only).
    for key in ('max_root_moment_n_m', 'max_root_moment_accel_n_m',
                'residual_root_moment_n_m', 'final_angle_error_rad', 'overshoot_rad'):
        assert graph[key] == pytest.approx(ref[key], rel=0.01, abs=1e-9), key
    for key in ('omega_1_estimate_rad_s', 'omega_2_estimate_rad_s', 'omega_1_refined_rad_s',
                'omega_1_used_rad_s'):
        assert (graph[key] is None) == (ref[key] is None), key
        if ref[key] is not None:
            assert graph[key] == pytest.approx(ref[key], rel=1e-9), key


@pytest.mark.parametrize('name', CONTROLLERS)
def test_recorded_ground_truth_equals_the_offline_run(runs, offline, name):
    summary_of(runs, name)
    rec = read_recording(runs[name][1])
    ref = offline[name]
    n = ref.t_s.size
    truth = rec.ground_truth
    assert truth['stamp_ns'].size == n
    np.testing.assert_array_equal(truth['stamp_ns'], np.arange(n) * 1_000_000)
    np.testing.assert_array_equal(truth['torque_n_m'], ref.torque_n_m)
    peak = np.abs(ref.root_moment_n_m).max()
    assert np.abs(truth['root_moment_n_m'] - ref.root_moment_n_m).max() <= 0.01 * peak
    np.testing.assert_allclose(truth['hub_angle_rad'], ref.hub_angle_rad, rtol=0, atol=1e-9)
    # The measurements (DAQ noise from the same seed) match too.
    meas = rec.measurement['root_moment_n_m'][:n]
    lsb_n_m = 10.0 / 4096 / CFG.sensors.gauge_gain_v_per_n_m
    assert np.abs(meas - ref.measured.root_moment_n_m).max() <= lsb_n_m
    # The applied torque the measurements carry is the plan's, sample for sample.
    np.testing.assert_array_equal(rec.command['torque_n_m'][:n], ref.torque_n_m)
    assert rec.status[-1]['state'] == 'done' and rec.status[-1]['samples'] == n
    # Every revision reached the driver before its first sample (lockstep: by design).
    assert rec.plan_events and all(e['late_samples'] == 0 and e['refused'] is None
                                   for e in rec.plan_events)
    assert len(rec.plans) == (1 if name != 'adl' else rec.status[-1]['plan']['revisions'])


@pytest.mark.parametrize('name', CONTROLLERS)
def test_recording_reads_with_rosbags(runs, name):
    summary_of(runs, name)
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with rosbag2.Reader(runs[name][1]) as bag:
        types = {c.topic: c.msgtype for c in bag.connections}
        assert types == {
            '/daq/raw': 'sensor_msgs/msg/JointState',
            '/ground_truth/joint_states': 'sensor_msgs/msg/JointState',
            '/sensors/joint_states': 'sensor_msgs/msg/JointState',
            '/torque_plan': 'trajectory_msgs/msg/JointTrajectory',
            '/torque_plan/final_until': 'builtin_interfaces/msg/Time',
            '/driver/plan_events': 'diagnostic_msgs/msg/DiagnosticArray',
            '/driver/state': 'diagnostic_msgs/msg/DiagnosticArray',
            '/estimate': 'diagnostic_msgs/msg/DiagnosticArray',
            '/estimate/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
            '/controller/status': 'diagnostic_msgs/msg/DiagnosticArray',
            '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray'}
        counts = {c.topic: c.msgcount for c in bag.connections}
        samples = round((summary_of(runs, name)['maneuver_time_s']
                         + CFG.maneuver.residual_window_s) * CFG.maneuver.sample_rate_hz)
        assert counts['/ground_truth/joint_states'] == samples
        assert counts['/daq/raw'] >= samples
        connection = next(c for c in bag.connections if c.topic == '/sensors/joint_states')
        first = next(bag.messages(connections=[connection]))
        msg = store.deserialize_cdr(first[2], connection.msgtype)
        assert list(msg.name) == ['hub_joint', 'beam_root_joint']
        assert msg.header.stamp.sec == 0 and msg.header.stamp.nanosec == 0


def test_no_node_process_is_left_behind(runs):
    for name in CONTROLLERS:
        summary_of(runs, name)
    assert node_processes() == []


def _start_and_wait_for_maneuver(tmp_path) -> subprocess.Popen:
    logs = tmp_path / 'logs'
    proc = subprocess.Popen(bringup_cmd('--controller', 'adl', '--json', '--keep-logs',
                                        str(logs)),
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    log = logs / 'adl_controller.log'
    wait_for(lambda: log.is_file() and 'driver armed' in log.read_text()
             or proc.poll() is not None, RUN_TIMEOUT_S, 'the maneuver to start')
    assert proc.poll() is None, proc.communicate()
    return proc


@pytest.mark.parametrize('sig, code', [(signal.SIGINT, 130), (signal.SIGTERM, 130)])
def test_interrupted_bringup_stops_every_node(tmp_path, sig, code):
    proc = _start_and_wait_for_maneuver(tmp_path)
    assert len(node_processes()) == 5
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == code, err
    assert 'interrupted' in err
    assert node_processes() == []


def test_killed_bringup_takes_its_nodes_along(tmp_path):
    proc = _start_and_wait_for_maneuver(tmp_path)
    proc.kill()
    proc.communicate(timeout=30)
    try:
        # The nodes get SIGTERM when their parent dies (PR_SET_PDEATHSIG).
        wait_for(lambda: node_processes() == [], 60, 'the nodes to exit')
    finally:
        for pid in node_processes():  # so that a failure here does not spoil other tests
            os.kill(pid, signal.SIGKILL)


def test_failing_node_is_named(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('plant_sim:\n  ros__parameters:\n    clock_period_s: -1.0\n')
    done = subprocess.run(bringup_cmd('--controller', 'bang_bang', '--params-file', str(bad)),
                          env=ENV, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    assert done.returncode == 1, done.stderr
    assert 'plant_sim exited with code 2' in done.stderr
    assert 'clock_period_s = -1.0 is out of range' in done.stderr
    assert node_processes() == []


def test_bad_input_is_refused_before_any_node_starts():
    done = subprocess.run(bringup_cmd('--controller', 'adl', '--plant-ei-scale', '-1'),
                          env=ENV, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and 'plant_ei_scale' in done.stderr, done.stderr
    assert node_processes() == []


def test_a_mismatched_plant_through_the_graph_equals_its_offline_run(tmp_path):
    """The ``--plant-*`` options reach plant_sim only: a hub 10 % lighter with 1 % damping
    and a 1 g tip mass, in lockstep, makes the same decisions as ``simulate`` on that plant
    (``model_mismatch`` raised, the other nodes keep the model), and the recording says
    which plant it was."""
    from adl_slew.recording.bag import info

    changes = {'hub_inertia_scale': 0.9, 'damping_ratio': 0.01, 'tip_mass_kg': 0.001}
    plant = CFG.plant.with_changes(**changes)
    path = tmp_path / 'adl.mcap'
    done = subprocess.run(bringup_cmd('--controller', 'adl', '--seed', str(SEED), '--json',
                                      '--record', str(path), '--plant-hub-inertia-scale',
                                      '0.9', '--plant-damping-ratio', '0.01',
                                      '--plant-tip-mass-kg', '0.001'),
                          env=ENV, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    ref = simulate(CFG, 'adl', plant=plant, seed=SEED).summary()
    assert done.returncode == expected_status(ref), done.stderr
    graph = json.loads(done.stdout)
    assert 'model_mismatch' in ref['flags']
    for key in ('switch_times_s', 'flags', 't_star_s', 'maneuver_time_s', 'a3_ratio',
                'omega_1_true_rad_s', 'plant_hub_inertia_kg_m2', 'plant_damping_ratio',
                'plant_tip_mass_kg'):
        assert same(graph[key], ref[key]), (key, graph[key], ref[key])
    assert graph['max_root_moment_n_m'] == pytest.approx(ref['max_root_moment_n_m'], rel=0.01)
    run = info(path)['run']
    assert run['plant'] == 'tip mass 0.001 kg, hub inertia x0.900, damping 0.01'
    assert run['plant_changes']['hub_inertia_scale'] == pytest.approx(0.9, rel=1e-14)
    assert node_processes() == []


def test_realtime_mode_runs_a_maneuver_at_the_wall_clock_rate(tmp_path):
    # At 250 Hz: at 1 kHz the five Python processes need most of this machine's two cores,
    # and a real-time test must not depend on what else runs on it.
    rate = 250.0
    config = tmp_path / 'table1_250hz.yaml'
    text = (Path(__file__).resolve().parents[1] / 'config' / 'table1.yaml').read_text()
    config.write_text(text.replace('sample_rate_hz: 1000.0', f'sample_rate_hz: {rate}'))
    path = tmp_path / 'rt.mcap'
    done = subprocess.run(bringup_cmd('--controller', 'bang_bang', '--mode', 'realtime',
                                      '--config', str(config), '--json', '--record',
                                      str(path)),
                          env=ENV, capture_output=True, text=True, timeout=RUN_TIMEOUT_S)
    # Bang-bang exceeds the allowable moment (asserted below): exit status 3.
    assert done.returncode == LIMIT_EXCEEDED, done.stderr
    summary = json.loads(done.stdout)
    duration = summary['maneuver_time_s'] + CFG.maneuver.residual_window_s
    rec = read_recording(path)
    # The plant streamed before the start, on the sample grid ...
    step = int(1e9 / rate)
    assert rec.daq['stamp_ns'].size > duration * rate
    assert set(np.diff(rec.daq['stamp_ns']) % step) == {0}
    # ... paced by the wall clock: no sample is stamped later than it was received.
    from mcap.reader import make_reader

    from adl_slew.contract import header_stamp_ns
    with open(path, 'rb') as stream:
        lags = [message.log_time - header_stamp_ns(message.data)
                for _, _, message in make_reader(stream).iter_messages(topics=['/daq/raw'])]
    assert min(lags) >= 0
    assert summary['max_root_moment_ratio'] > 1.0  # bang-bang exceeds the allowable moment
    assert node_processes() == []


def test_the_environment_takes_the_discovery_profile_unless_the_lab_names_its_own():
    from adl_slew.graph.bringup import discovery_profile_path

    profile = discovery_profile_path()
    assert profile is not None and profile.name == 'fastdds_discovery.xml'
    text = profile.read_text()
    assert 'is_default_profile="true"' in text and '<leaseAnnouncement>' in text
    base = {'PATH': os.environ.get('PATH', '')}
    env = ros_environment(base, domain_id=7)
    assert env['FASTRTPS_DEFAULT_PROFILES_FILE'] == str(profile)
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST' and env['ROS_DOMAIN_ID'] == '7'
    for name in ('FASTRTPS_DEFAULT_PROFILES_FILE', 'FASTDDS_DEFAULT_PROFILES_FILE'):
        own = ros_environment({**base, name: '/lab/dds.xml'})
        assert own[name] == '/lab/dds.xml'
        assert all(own.get(other) in (None, '/lab/dds.xml')
                   for other in ('FASTRTPS_DEFAULT_PROFILES_FILE',
                                 'FASTDDS_DEFAULT_PROFILES_FILE'))
    other_rmw = ros_environment({**base, 'RMW_IMPLEMENTATION': 'rmw_cyclonedds_cpp'})
    assert 'FASTRTPS_DEFAULT_PROFILES_FILE' not in other_rmw


def test_a_gated_process_waits_for_its_release_and_ends_cleanly_without_it(tmp_path):
    import io

    from adl_slew.graph.bringup import NodeProcess, stop_all
    from adl_slew.nodes import gate

    # The gate itself: open only on 'go'; no gate without the variable.
    os.environ.pop(gate.START_GATE_ENV, None)
    assert gate.wait_at_gate(io.StringIO(''))
    env = {**os.environ, gate.START_GATE_ENV: '1'}
    code = ('import sys, time; from adl_slew.nodes.gate import wait_at_gate; '
            'ok = wait_at_gate(); print("joined" if ok else "ended", flush=True); '
            'time.sleep(30 if ok else 0); sys.exit(0)')
    procs = [NodeProcess(name, [sys.executable, '-c', code], tmp_path / f'{name}.log')
             for name in ('released', 'refused')]
    for proc in procs:
        proc.start(env, gated=True)
    time.sleep(0.5)
    # Neither has passed its gate before it is opened.
    assert all(proc.exit_code() is None for proc in procs)
    assert procs[0].release() and not procs[0].release()
    # stop_all closes the other's gate and lets it end by itself (status 0) before any
    # signal; the released one is stopped by SIGINT as a node would be.
    codes = stop_all(procs)
    assert codes['refused'] == 0
    assert (tmp_path / 'refused.log').read_text().strip() == 'ended'
    assert (tmp_path / 'released.log').read_text().startswith('joined\n')
    assert codes['released'] != 0  # this stand-in has no SIGINT handler: KeyboardInterrupt


def test_readiness_waits_for_the_monitor_to_name_every_node_and_a_nameless_clock_is_traced():
    from types import SimpleNamespace

    from adl_slew.graph import bringup

    graph = [('plant_sim', '/'), ('recorder', '/'), ('plant_sim', '/other')]
    node = SimpleNamespace(get_namespace=lambda: '/',
                           get_node_names_and_namespaces=lambda: graph)
    monitor = SimpleNamespace(node=node)
    names = ('plant_sim', 'sensor_publisher', 'recorder')
    procs = [SimpleNamespace(name=name) for name in names]
    assert bringup._names_unseen(monitor, procs) == [
        "sensor_publisher: not on the monitor's graph yet"]
    graph.append(('sensor_publisher', '/'))
    assert bringup._names_unseen(monitor, procs) == []
    # A /clock publisher without a node: the message says whose participant it is.
    gid = bytes([1, 15, 0x78, 0xfd]) + (4660).to_bytes(2, 'little') + bytes(10)
    nameless = SimpleNamespace(node_name='_NODE_NAME_UNKNOWN_', endpoint_gid=list(gid))
    assert 'pid 4660 mod 65536' in bringup._endpoint_owner(nameless)
    named = SimpleNamespace(node_name='plant_sim', endpoint_gid=list(gid))
    assert bringup._endpoint_owner(named) == ''


class _HungTeardown(bringup.BringupHooks):
    """Once the maneuver is done, freezes the estimator (SIGSTOP): to the bringup it is a
    node whose teardown never ends, as rclpy's did in 1-3 of 45 real-time bringups."""

    def __init__(self):
        self.summary = None

    def on_maneuver_done(self, processes, monitor):
        for proc in processes:
            if proc.name == 'etfe_estimator':
                os.kill(proc.popen.pid, signal.SIGSTOP)

    def on_summary(self, summary):
        self.summary = summary


def test_a_node_that_does_not_exit_after_the_maneuver_keeps_the_runs_figures(
        monkeypatch, tmp_path):
    import io

    for key, value in ENV.items():
        monkeypatch.setenv(key, value)
    hooks = _HungTeardown()
    out = io.StringIO()
    args = bringup.build_parser().parse_args(['--controller', 'adl', '--seed', str(SEED),
                                              '--json', '--record', str(tmp_path / 'r.mcap')])
    with pytest.raises(bringup.ShutdownError) as caught:
        bringup.run_bringup(args, out=out, hooks=hooks)
    message = str(caught.value)
    assert 'the maneuver ran and its summary is above' in message
    assert 'etfe_estimator exited with code -9 on shutdown' in message
    assert message.count('exited with code') == 1  # the other four exited cleanly
    # The figures are the run's, printed and handed on, and equal the offline run's.
    printed = json.loads(out.getvalue())
    ref = offline_summary('adl')
    assert printed == hooks.summary == caught.value.summary
    assert printed['flags'] == ref['flags']
    assert same(printed['switch_times_s'], ref['switch_times_s'])
    assert caught.value.outcome.status == expected_status(ref) == 0
    assert node_processes() == []


@pytest.mark.parametrize('status, code', [(0, 1), (4, 1), (LIMIT_EXCEEDED, LIMIT_EXCEEDED)])
def test_an_unclean_exit_after_the_maneuver_is_status_1_unless_the_limit_was_exceeded(
        monkeypatch, capsys, status, code):
    from adl_slew.graph.outcome import Outcome

    told = Outcome(status, ('a reason',) if status else ())

    def run(args, err=None):
        raise bringup.ShutdownError('the maneuver ran ..., but recorder exited with code -9',
                                    {'max_root_moment_ratio': 0.9}, told)

    monkeypatch.setattr(bringup, 'run_bringup', run)
    assert bringup.cmd_bringup(None) == code
    err = capsys.readouterr().err
    assert 'recorder exited with code -9' in err
    assert ('a reason' in err) == bool(status)


def test_a_teardown_cut_short_is_told_from_the_nodes_log(tmp_path):
    log = tmp_path / 'etfe_estimator.log'
    proc = bringup.NodeProcess('etfe_estimator', ['true'], log)
    assert not proc.teardown_cut_short()  # no log yet
    log.write_text('[INFO] [1.0] [etfe_estimator]: shutting down (outputs closed)\n')
    assert not proc.teardown_cut_short()
    log.write_text(log.read_text() + 'Timeout (0:00:05)!\nThread 0x00007f (most recent call '
                   'first):\n  File "base.py", line 845 in run\n')
    assert proc.teardown_cut_short()
