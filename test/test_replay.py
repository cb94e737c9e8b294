"""``adl-slew replay``: the recorded inputs of a lockstep run, replayed into a live
``etfe_estimator`` process (and nothing else of the testbed), give the estimates recorded
live; the reading side (order, filter, offset, QoS metadata) and bad input need no graph.
One lockstep bringup per session, on this session's DDS domain."""
import argparse
import json
import signal
import subprocess
import sys
import time

import pytest
import yaml

pytest.importorskip('rclpy')
pytest.importorskip('mcap_ros2')

from adl_slew.graph import replay  # noqa: E402
from adl_slew.graph.bringup import (NodeProcess, node_overrides, package_paths,  # noqa: E402
                                    ros_environment, stop_all)
from adl_slew.core.params import default_config_path, load_config  # noqa: E402
from adl_slew.recording.mcap_files import read_recording  # noqa: E402
from conftest import DOMAIN_ID  # noqa: E402

ENV = ros_environment(domain_id=DOMAIN_ID)
CFG = load_config()
SEED = 3
TIMEOUT_S = 300
ESTIMATOR_INPUTS = ('/sensors/joint_states', '/controller/status')


@pytest.fixture(scope='module')
def live(tmp_path_factory):
    """A recorded lockstep ADL bringup: (mcap path, its JSON summary)."""
    path = tmp_path_factory.mktemp('live') / 'adl.mcap'
    done = subprocess.run([sys.executable, '-m', 'adl_slew.graph.bringup', '--controller', 'adl',
                           '--seed', str(SEED), '--json', '--record', str(path)],
                          env=ENV, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    return path, json.loads(done.stdout)


# ----------------------------------------------------------------------------- no graph
def test_offered_qos_reads_both_rosbag2_layouts():
    jazzy = ('- history: keep_last\n  depth: 1\n  reliability: reliable\n'
             '  durability: transient_local\n  deadline: {sec: 9223372036, nsec: 854775807}\n')
    assert replay.offered_qos(jazzy) == {'history': 'keep_last', 'depth': 1,
                                         'reliability': 'reliable',
                                         'durability': 'transient_local'}
    humble = '- history: 3\n  depth: 0\n  reliability: 2\n  durability: 2\n'
    assert replay.offered_qos(humble) == {'history': 'keep_last', 'depth': 1000,
                                          'reliability': 'best_effort',
                                          'durability': 'volatile'}
    assert replay.offered_qos('') == replay.DEFAULT_QOS
    with pytest.raises(ValueError, match="reliability = 'sometimes' is not allowed"):
        replay.offered_qos('- reliability: sometimes\n')


def test_bad_input_is_refused_naming_it(live, tmp_path, capsys):
    path, _ = live
    cases = [([str(tmp_path / 'missing.mcap')], 'no such file'),
             ([str(path), '--rate', '0'], 'rate = 0.0 is not allowed'),
             ([str(path), '--rate', '-2'], 'rate = -2.0 is not allowed'),
             ([str(path), '--topics', '/sensors/joint_states', 'nope'],
              '--topics /nope is not allowed: not in adl.mcap'),
             ([str(path), '--start-offset', '-1'], 'start_offset = -1.0 is not allowed')]
    not_mcap = tmp_path / 'text.mcap'
    not_mcap.write_text('hello')
    cases.append(([str(not_mcap)], 'is not a readable MCAP file'))
    for argv, message in cases:
        assert replay.main(argv) == 2, argv
        err = capsys.readouterr().err
        assert err.startswith('adl-slew replay: error: ') and message in err, err


def test_read_bag_orders_filters_and_offsets(live):
    path, _ = live
    channels, messages, first = replay.read_bag(path, ['sensors/joint_states',
                                                       '/controller/status'])
    assert set(channels) == {'/sensors/joint_states', '/controller/status'}
    times = [m[0] for m in messages]
    assert times == sorted(times) and times[0] >= first
    rec = read_recording(path)
    assert channels['/sensors/joint_states'].count == rec.counts['/sensors/joint_states']
    assert channels['/sensors/joint_states'].qos['reliability'] == 'reliable'
    assert channels['/sensors/joint_states'].qos['durability'] == 'volatile'
    assert channels['/controller/status'].qos['durability'] == 'transient_local'
    assert channels['/sensors/joint_states'].type_name == 'sensor_msgs/msg/JointState'
    _, later, _ = replay.read_bag(path, ['sensors/joint_states'], start_offset_s=1.0)
    assert later and all(m[0] >= first + 1_000_000_000 for m in later)
    assert len(later) < channels['/sensors/joint_states'].count


# ----------------------------------------------------------------------------- graph
class _EstimateListener:
    """A test node that collects the ``estimate`` values (latched reader)."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor

        from adl_slew import contract
        from adl_slew.nodes import conversions

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=DOMAIN_ID)
        self.node = rclpy.create_node('estimate_listener', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.estimates = []
        qos = replay.qos_profile({'reliability': 'reliable', 'durability': 'transient_local',
                                  'history': 'keep_last',
                                  'depth': contract.LATCHED_READER_DEPTH})
        self.node.create_subscription(
            DiagnosticArray, contract.ESTIMATE.name,
            lambda msg: self.estimates.append(conversions.diagnostic_values(msg)), qos)

    def spin(self, seconds=0.05):
        self.executor.spin_once(timeout_sec=seconds)

    def close(self):
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)


def _estimator_process(tmp_path) -> NodeProcess:
    """``etfe_estimator`` alone, with the bringup's parameter files for a lockstep run."""
    run = argparse.Namespace(controller='adl', estimator=None, mode='lockstep', seed=SEED)
    overrides = tmp_path / 'overrides.yaml'
    overrides.write_text(yaml.safe_dump(node_overrides(run, CFG.plant, tmp_path / 'x.mcap')))
    argv = [sys.executable, '-m', 'adl_slew.nodes.etfe_estimator', '--ros-args',
            '--params-file', str(default_config_path()), '--params-file',
            str(package_paths()[1]), '--params-file', str(overrides)]
    return NodeProcess('etfe_estimator', argv, tmp_path / 'etfe_estimator.log')


def test_replay_into_a_live_estimator_gives_the_live_estimate(live, tmp_path):
    path, summary = live
    recorded = [e for e in read_recording(path).estimates if e['level'] == 0]
    assert [e['window'] for e in recorded] == ['initial', 'refined_1', 'refined_2', 'refined_3']
    listener = _EstimateListener()
    estimator = _estimator_process(tmp_path)
    player = None
    try:
        estimator.start(ENV)
        player = subprocess.Popen(
            [sys.executable, '-m', 'adl_slew.graph.replay', str(path), '--clock',
             '--wait-for-subscribers', '120', '--topics', *ESTIMATOR_INPUTS],
            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            start_new_session=True)
        deadline = time.monotonic() + TIMEOUT_S
        while len(listener.estimates) < len(recorded):
            listener.spin()
            assert estimator.exit_code() is None, estimator.log_tail()
            assert player.poll() in (None, 0), player.communicate()
            assert time.monotonic() < deadline, (listener.estimates, estimator.log_tail())
        _, err = player.communicate(timeout=TIMEOUT_S)
        assert player.returncode == 0, err
    finally:
        if player is not None and player.poll() is None:
            player.kill()
            player.communicate()
        stop_all([estimator])
        listener.close()
    for got, want in zip(listener.estimates, recorded):
        assert got['window'] == want['window']
        assert got['n_samples'] == want['n_samples']
        assert got['t_star_s'] == want['t_star_s']
        # The same samples reach it, so the same arithmetic gives the same numbers, exactly.
        assert got['omega_1_rad_s'] == want['omega_1_rad_s']
        assert got['omega_2_rad_s'] == want['omega_2_rad_s']
        assert got['static_gain_n_m_per_n_m'] == want['static_gain_n_m_per_n_m']
    assert listener.estimates[0]['omega_1_rad_s'] == pytest.approx(
        summary['omega_1_estimate_rad_s'], rel=1e-9)


def test_ctrl_c_stops_a_replay_cleanly(live):
    path, _ = live
    listener = _EstimateListener()
    player = subprocess.Popen(
        [sys.executable, '-m', 'adl_slew.graph.replay', str(path), '--rate', '0.05', '--topics',
         '/sensors/joint_states'],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        start_new_session=True)
    try:
        deadline = time.monotonic() + TIMEOUT_S
        # Its publisher is in the graph: it is replaying (its signal handler is set before).
        while listener.node.count_publishers('/sensors/joint_states') == 0:
            listener.spin()
            assert player.poll() is None, player.communicate()
            assert time.monotonic() < deadline
        player.send_signal(signal.SIGINT)
        _, err = player.communicate(timeout=30)
    finally:
        if player.poll() is None:
            player.kill()
            player.communicate()
        listener.close()
    assert player.returncode == 130 and 'interrupted' in err, err
