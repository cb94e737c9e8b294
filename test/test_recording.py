"""The recorder's guarantees, through real bringups: the run's description is in the file
(``adl_slew.run``), the file is a native rosbag2 MCAP whose every message decodes with rosbags,
no message of the 1 kHz streams is lost, and a recorder killed with SIGKILL during a real-time
run loses at most the last 200 ms, recoverably. Two bringups (one lockstep, one real time),
on this session's DDS domain."""
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('mcap_ros2')
rosbag2 = pytest.importorskip('rosbags.rosbag2')

from adl_slew import __version__  # noqa: E402
from adl_slew.graph.bringup import node_pids, ros_environment  # noqa: E402
from adl_slew.core.params import estimation_window_ends, load_config  # noqa: E402
from adl_slew import contract  # noqa: E402
from adl_slew.recording.mcap_files import (read_recording, read_run_info,  # noqa: E402
                                           recover_file, type_hash)
from conftest import DOMAIN_ID  # noqa: E402

ENV = ros_environment(domain_id=DOMAIN_ID)
CFG = load_config()
SEED = 5
EI_SCALE = 1.2
TIMEOUT_S = 300
#: Issue 4: a killed recorder loses at most this much [s].
MAX_LOSS_S = 0.2


def bringup_cmd(*args) -> list:
    return [sys.executable, '-m', 'adl_slew.graph.bringup', *args]


@pytest.fixture(scope='module')
def lockstep(tmp_path_factory):
    """A recorded lockstep ADL bringup on a stiffer plant: (mcap path, JSON summary)."""
    path = tmp_path_factory.mktemp('lockstep') / 'adl.mcap'
    done = subprocess.run(bringup_cmd('--controller', 'adl', '--seed', str(SEED),
                                      '--plant-ei-scale', str(EI_SCALE), '--json',
                                      '--record', str(path)),
                          env=ENV, capture_output=True, text=True, timeout=TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    return path, json.loads(done.stdout)


def test_the_run_description_is_in_the_file(lockstep):
    path, summary = lockstep
    info = read_run_info(path)
    assert info is not None
    assert (info.controller, info.estimator, info.seed, info.mode, info.source) == (
        'adl', 'model_fit', SEED, 'lockstep', 'adl-slew bringup')
    # The simulated plant differs from the model the controller and the estimator use.
    assert info.plant.flexural_rigidity_n_m2 == pytest.approx(
        EI_SCALE * CFG.plant.flexural_rigidity_n_m2, rel=1e-12)
    assert info.plant.flexural_rigidity_n_m2 == pytest.approx(summary['plant_ei_n_m2'])
    assert info.config == CFG
    assert info.package_version == __version__


def test_the_file_is_a_native_rosbag2_mcap(lockstep):
    path, _ = lockstep
    from mcap.reader import make_reader

    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        stats = summary.statistics
        entries = {e.name: e for e in contract.RECORDED}
        assert {c.topic for c in summary.channels.values()} == {'/' + n for n in entries}
        for channel_id, channel in summary.channels.items():
            entry = entries[channel.topic[1:]]
            schema = summary.schemas[channel.schema_id]
            assert (schema.name, schema.encoding) == (entry.type_name, 'ros2msg')
            assert channel.message_encoding == 'cdr'
            assert channel.metadata['topic_type_hash'] == type_hash(entry.type_name)
            qos = channel.metadata['offered_qos_profiles']
            latched = entry.qos_profile.transient_local
            assert f'depth: {entry.qos_profile.depth}\n' in qos
            assert ('durability: transient_local' in qos) == latched
            assert stats.channel_message_counts[channel_id] > 0, channel.topic
        assert stats.message_count == sum(stats.channel_message_counts.values())


def test_every_message_decodes_with_rosbags_and_none_is_lost(lockstep):
    path, summary = lockstep
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    stamps: dict = {}
    with rosbag2.Reader(path) as bag:
        counts = {c.topic: c.msgcount for c in bag.connections}
        for connection, _, raw in bag.messages():
            msg = store.deserialize_cdr(raw, connection.msgtype)
            stamp = msg.header.stamp if hasattr(msg, 'header') else msg  # final_until: a Time
            stamps.setdefault(connection.topic, []).append(
                stamp.sec * 1_000_000_000 + stamp.nanosec)
    assert {t: len(s) for t, s in stamps.items()} == counts
    rec = read_recording(path)
    n = rec.status[-1]['samples']
    assert n == round((summary['maneuver_time_s'] + CFG.maneuver.residual_window_s)
                      * CFG.maneuver.sample_rate_hz)
    grid = np.arange(n, dtype=np.int64) * 1_000_000
    # Lockstep: the plant executes samples 0..n-1 (as far as the plan is final: the end of
    # the residual window), with the DAQ reading and the ground truth of each; the sensor
    # node republishes every reading. Each stream is complete, once per sample, in order.
    for topic, samples in (('/ground_truth/joint_states', n), ('/daq/raw', n),
                           ('/sensors/joint_states', n)):
        np.testing.assert_array_equal(np.sort(stamps[topic]), np.arange(samples) * 1_000_000,
                                      err_msg=topic)
        assert counts[topic] == samples, topic
    np.testing.assert_array_equal(rec.command['stamp_ns'], grid)
    # One estimate (and its diagnostics) per window of the estimator.
    t_star = summary['t_star_s']
    windows = estimation_window_ends(round(t_star * CFG.maneuver.sample_rate_hz),
                                     CFG.estimator, CFG.maneuver.dt_s)
    assert counts['/estimate'] == counts['/estimate/diagnostics'] == len(windows)
    assert [e['n_samples'] for e in rec.estimates] == list(windows)
    # Every controller status from idle to done, each one a change.
    states = [s['state'] for s in rec.status]
    assert states[0] == 'idle' and states[-1] == 'done' and 'running' in states
    assert all(a != b for a, b in zip(rec.status, rec.status[1:]))


def _recorder_pid() -> int | None:
    pids = node_pids(DOMAIN_ID, 'recorder')
    return pids[0] if pids else None


def test_a_recorder_killed_in_a_realtime_run_loses_at_most_200_ms(tmp_path):
    path = tmp_path / 'killed.mcap'
    logs = tmp_path / 'logs'
    proc = subprocess.Popen(bringup_cmd('--controller', 'adl', '--mode', 'realtime',
                                        '--record', str(path), '--keep-logs', str(logs)),
                            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        log = logs / 'adl_controller.log'
        deadline = time.monotonic() + TIMEOUT_S
        while not (log.is_file() and 'driver armed' in log.read_text()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, 'the maneuver did not start'
            time.sleep(0.05)
        time.sleep(1.0)  # into the maneuver (the scenario, not a synchronisation)
        pid = _recorder_pid()
        assert pid is not None
        kill_ns = time.time_ns()  # plant time: real-time mode stamps with the wall clock
        os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 1 and 'recorder exited with code -9' in err, err
    # The killed file has no summary; its description is readable all the same.
    assert read_run_info(path).mode == 'realtime'
    repaired = tmp_path / 'repaired.mcap'
    assert recover_file(path, repaired).messages > 0
    assert read_run_info(repaired).mode == 'realtime'
    rec = read_recording(repaired)
    # The plant's time at the kill against the last of its samples on file: this adds what
    # was still in flight to the recorder (a CPU-starved recorder lags by seconds on a loaded
    # VM), so it is not asserted against 200 ms; scripts/bench_recorder_kill.py measures it.
    for name in ('daq', 'ground_truth'):
        assert kill_ns > int(getattr(rec, name)['stamp_ns'].max()), name
    assert rec.measurement['stamp_ns'].size > 0 and rec.command['stamp_ns'].size > 0
    # What the recorder loses by being killed: of what it had received (log time: its wall
    # clock here), at most the last 200 ms.
    from mcap.reader import make_reader
    with open(repaired, 'rb') as stream:
        last_log_ns = max(m.log_time for _, _, m in make_reader(stream).iter_messages())
    assert 0.0 < (kill_ns - last_log_ns) / 1e9 <= MAX_LOSS_S
    # What was recovered is complete up to its end: no gap on the sample grid.
    dt_ns = int(1e9 / CFG.maneuver.sample_rate_hz)
    assert set(np.diff(rec.daq['stamp_ns'])) == {dt_ns}


def test_a_recorder_without_run_info_describes_the_run_from_its_parameters(tmp_path):
    """A lab's recorder (``ros2 run``, no ``run_info``): the record still says what it knows."""
    import rclpy
    from rclpy.parameter import Parameter

    from adl_slew.nodes.recorder import Recorder

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=DOMAIN_ID)
    path = tmp_path / 'lab.mcap'
    values = [Parameter(f'{g}.{k}', value=v) for g, d in CFG.to_dict().items()
              for k, v in d.items()]
    try:
        node = Recorder(context=context, parameter_overrides=values + [
            Parameter('output_path', value=str(path))])
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
    info = read_run_info(path)
    assert (info.controller, info.seed, info.mode) == ('unknown', -1, 'realtime')
    assert info.config == CFG and info.plant == CFG.plant
    assert 'no run_info' in info.source
    with pytest.raises(ValueError, match='run_info'):
        from adl_slew.nodes.recorder import _check_run_info
        _check_run_info('{not json')
