"""Offline bags, recovery and offline estimation, without ROS: a simulated run written as a
bag gives back exactly the simulation's summary and estimates; rosbags reads every topic
with its type; a truncated copy recovers everything flushed before the cut; the commands run
without importing rclpy and name the argument of bad input."""
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('mcap_ros2')

from adl_slew import contract  # noqa: E402
from adl_slew.recording import bag, offline  # noqa: E402
from adl_slew.tools.sweep import sweep, sweep_bag_name  # noqa: E402
from adl_slew.core.params import estimation_window_ends, load_config  # noqa: E402
from adl_slew.core.simulate import simulate  # noqa: E402
from adl_slew.recording.mcap_files import (RUN_METADATA_NAME, maneuver_result,  # noqa: E402
                                           read_recording, read_run_info, recover_file)

CFG = load_config()
SEED = 3
PLANT = CFG.plant.with_changes(ei_scale=1.2)


@pytest.fixture(scope='module')
def runs(tmp_path_factory):
    """{controller: (SimulationResult, offline bag)} on a stiffer plant than the model."""
    out = {}
    base = tmp_path_factory.mktemp('offline')
    for name in ('bang_bang', 'adl'):
        result = simulate(CFG, name, plant=PLANT, seed=SEED)
        out[name] = (result, offline.write_offline_bag(base / f'{name}.mcap', result, CFG))
    return out


def test_round_trip_gives_the_simulation_summary_exactly(runs):
    for name, (result, path) in runs.items():
        info = read_run_info(path)
        assert (info.controller, info.seed, info.mode) == (name, SEED, 'offline')
        assert info.plant == PLANT and info.config.plant == CFG.plant
        again = maneuver_result(read_recording(path), info.config, info.plant,
                                info.controller, info.seed)
        assert again.summary() == result.summary(), name
        np.testing.assert_array_equal(again.root_moment_n_m, result.root_moment_n_m)
        np.testing.assert_array_equal(again.measured.root_moment_n_m,
                                      result.measured.root_moment_n_m)


def test_lost_measurements_are_nan_and_lost_ground_truth_is_refused(runs):
    # Sensor loss (real time): the metrics still come from the complete ground truth.
    result, path = runs['adl']
    info = read_run_info(path)
    rec = read_recording(path)
    drop = np.arange(rec.measurement['stamp_ns'].size) % 20 == 7
    rec.measurement = {k: v[~drop] for k, v in rec.measurement.items()}
    again = maneuver_result(rec, info.config, info.plant, info.controller, info.seed)
    assert again.summary() == result.summary()
    lost = np.isnan(again.measured.root_moment_n_m)
    assert lost.sum() == drop[:lost.size].sum() > 0
    rec.ground_truth = {k: v[1:] for k, v in rec.ground_truth.items()}
    with pytest.raises(ValueError, match='ground_truth/joint_states'):
        maneuver_result(rec, info.config, info.plant, info.controller, info.seed)


def test_streams_hold_every_sample_once_on_the_sample_grid(runs):
    result, path = runs['adl']
    rec = read_recording(path)
    n = result.t_s.size
    grid = np.arange(n, dtype=np.int64) * 1_000_000
    for part in (rec.ground_truth, rec.measurement, rec.command, rec.daq):
        np.testing.assert_array_equal(part['stamp_ns'], grid)
    np.testing.assert_array_equal(rec.command['torque_n_m'], result.torque_n_m)
    # Encoder counts are integers that give the measured angle back.
    counts = rec.daq['encoder_counts']
    np.testing.assert_array_equal(counts, np.round(counts))
    np.testing.assert_array_equal(counts * 2 * np.pi / CFG.sensors.encoder_counts_per_rev,
                                  result.measured.hub_angle_rad)
    np.testing.assert_array_equal(rec.daq['gauge_v'], result.measured.gauge_v)
    # The true rate (not kept by the simulation) is the derivative of the true angle.
    rate = rec.ground_truth['hub_rate_rad_s']
    slope = np.diff(result.hub_angle_rad) / CFG.maneuver.dt_s
    mid = 0.5 * (rate[1:] + rate[:-1])
    assert np.abs(slope - mid).max() < 1e-3 * np.abs(rate).max()


def test_rosbags_reads_every_topic_with_its_type(runs):
    rosbags_reader = pytest.importorskip('rosbags.rosbag2')
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    result, path = runs['adl']
    n = result.t_s.size
    with rosbags_reader.Reader(path) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {t.resolved(): t.type_name for t in contract.RECORDED}
        decoded: dict = {}
        for connection, _, raw in reader.messages():
            msg = store.deserialize_cdr(raw, connection.msgtype)
            decoded.setdefault(connection.topic, []).append(msg)
    for topic in ('/daq/raw', '/ground_truth/joint_states', '/sensors/joint_states'):
        assert len(decoded[topic]) == n, topic
    plan, = decoded['/torque_plan']
    assert plan.header.frame_id == 'offline' and list(plan.joint_names) == ['hub_joint']
    times = [p.time_from_start.sec * 10 ** 9 + p.time_from_start.nanosec for p in plan.points]
    held = np.array([plan.points[np.searchsorted(times, k * 1_000_000, side='right') - 1]
                     .effort[0] for k in range(n)])
    np.testing.assert_array_equal(held, result.torque_n_m)
    assert decoded['/sensors/joint_states'][7].effort[0] == result.torque_n_m[7]
    assert decoded['/daq/raw'][7].position[2] == result.torque_n_m[7]
    truth = decoded['/ground_truth/joint_states'][100]
    assert list(truth.name) == ['hub_joint', 'beam_root_joint']
    assert truth.effort[1] == result.root_moment_n_m[100]
    values = {kv.key: json.loads(kv.value)
              for kv in decoded['/controller/status'][-1].status[0].values}
    assert values['state'] == 'done' and values['samples'] == n
    windows = len(estimation_window_ends(0, CFG.estimator, CFG.maneuver.dt_s))
    assert windows == 4  # t*, and the refinements for t3, the hold and t4..t8
    assert len(decoded['/estimate']) == len(decoded['/estimate/diagnostics']) == windows


def test_layout_is_the_contract_with_its_qos_metadata(runs):
    """Channels, types and offered QoS of an offline bag are those of the contract (the bytes
    are the contract's encoders, checked against rosbags above and rclpy in the node tests)."""
    from mcap.reader import make_reader

    from adl_slew import contract

    _, path = runs['adl']
    with open(path, 'rb') as stream:
        summary = make_reader(stream).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    assert list(channels) == [t.resolved() for t in contract.RECORDED]
    for entry in contract.RECORDED:
        channel = channels[entry.resolved()]
        assert summary.schemas[channel.schema_id].name == entry.type_name
        qos = channel.metadata['offered_qos_profiles']
        assert f'depth: {entry.qos_profile.depth}\n' in qos
        assert ('transient_local' in qos) == entry.qos_profile.transient_local


def test_estimate_from_the_bag_equals_the_recorded_and_simulated_estimates(runs):
    result, path = runs['adl']
    out = offline.estimate_recording(path)
    assert out['estimator'] == CFG.estimator.name
    assert out['t_star_s'] == result.status.t_star_s
    windows = out['windows']
    assert [w['window'] for w in windows] == ['initial', 'refined_1', 'refined_2', 'refined_3']
    assert all(w['equal_to_live'] for w in windows)
    assert windows[0]['omega_1_rad_s'] == result.estimate.omega_1_rad_s
    assert windows[-1]['omega_1_rad_s'] == result.refined_estimate.omega_1_rad_s
    assert windows[0]['n_samples'] == result.estimate.n_samples
    # Another estimator on the same recorded data: compared, not equal.
    other = offline.estimate_recording(path, 'etfe')
    assert other['estimator'] == 'etfe'
    assert [w['n_samples'] for w in other['windows']] == [w['n_samples'] for w in windows]
    assert not any(w['equal_to_live'] for w in other['windows'])
    assert other['windows'][0]['omega_2_rad_s'] > 0


def _messages(path) -> list:
    from mcap.reader import make_reader

    with open(path, 'rb') as stream:
        return [(c.topic, m.log_time, m.data) for _, c, m
                in make_reader(stream).iter_messages(log_time_order=False)]


def _flushed(path) -> list:
    """(end offset, messages so far) after each complete chunk and metadata record."""
    from mcap.records import Chunk, Message, Metadata
    from mcap.stream_reader import StreamReader, breakup_chunk

    ends, count = [], 0
    with open(path, 'rb') as stream:
        for record in StreamReader(stream, emit_chunks=True).records:
            if isinstance(record, Chunk):
                count += sum(isinstance(r, Message) for r in breakup_chunk(record))
                ends.append((stream.tell(), count))
            elif isinstance(record, Metadata):
                ends.append((stream.tell(), count))
    return ends


def test_recover_keeps_everything_flushed_before_the_cut(runs, tmp_path):
    _, path = runs['adl']
    original = _messages(path)
    data = path.read_bytes()
    flushed = _flushed(path)
    assert len(flushed) > 5
    chunk_end = flushed[len(flushed) // 2][0]
    cuts = [8, 200, chunk_end, chunk_end + 1] + [len(data) * i // 7 for i in range(1, 7)]
    for cut in cuts:
        damaged = tmp_path / f'cut_{cut}.mcap'
        damaged.write_bytes(data[:cut])
        repaired = tmp_path / f'repaired_{cut}.mcap'
        expected = max([count for end, count in flushed if end <= cut], default=0)
        if expected == 0:
            # Nothing readable: refused, and no empty file is written.
            with pytest.raises(ValueError, match='no readable message'):
                recover_file(damaged, repaired)
            assert not repaired.exists()
            continue
        report = recover_file(damaged, repaired)
        got = _messages(repaired)
        assert len(got) == report.messages == expected, cut
        assert got == original[:expected], cut
        assert not report.had_footer
        if cut > flushed[0][0]:
            assert report.metadata == (RUN_METADATA_NAME,)
            assert read_run_info(repaired).seed == SEED
    # A complete file is rewritten whole.
    report = recover_file(path, tmp_path / 'whole.mcap')
    assert report.had_footer and report.messages == len(original)
    assert _messages(tmp_path / 'whole.mcap') == original


def test_sweep_record_writes_one_bag_per_run_named_by_run_scale_and_seed(tmp_path):
    controllers = [('bang_bang', CFG, 'bang_bang', None), ('dl', CFG, 'dl', None)]
    rows = sweep(CFG, controllers, [1], scales=(0.8,), record=tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(sweep_bag_name(label, 0.8, 1) for label, *_ in controllers)
    for row in rows:
        info = read_run_info(row['bag'])
        assert (info.seed, info.controller) == (1, row['run'])
        assert info.plant == CFG.plant.with_changes(ei_scale=0.8)
        again = maneuver_result(read_recording(row['bag']), info.config, info.plant,
                                info.controller, info.seed).summary()
        for key, value in again.items():
            assert row[key] == value, key


def test_commands_run_without_rclpy(runs, tmp_path):
    _, adl = runs['adl']
    _, bb = runs['bang_bang']
    cut = tmp_path / 'cut.mcap'
    cut.write_bytes(adl.read_bytes()[:300_000])
    script = f"""
import contextlib, io, json, sys
from adl_slew.recording import bag, offline
from adl_slew.tools import compare
out = io.StringIO()
with contextlib.redirect_stdout(out):
    codes = [bag.main(['info', {str(adl)!r}]), bag.main(['info', {str(cut)!r}]),
             bag.main(['recover', {str(cut)!r}, {str(tmp_path / 'rec.mcap')!r}]),
             offline.main([{str(adl)!r}]), offline.main([{str(adl)!r}, '--json']),
             compare.main([{str(adl)!r}, {str(bb)!r}, '--out', {str(tmp_path / 'cmp')!r}])]
print(json.dumps({{'codes': codes, 'rclpy': 'rclpy' in sys.modules,
                  'text': out.getvalue()}}))
"""
    done = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr
    out = json.loads(done.stdout.splitlines()[-1])
    assert out['codes'] == [0] * 6
    assert out['rclpy'] is False
    text = out['text']
    assert 'Topic: /ground_truth/joint_states' in text and 'INCOMPLETE' in text
    assert 'recovered' in text and 'initial' in text and '| adl |' in text
    for name in ('table2.md', 'table2.csv', 'table2.json', 'runs.png', 'spectrum.png'):
        assert (tmp_path / 'cmp' / name).stat().st_size > 0


@pytest.mark.parametrize('argv, words', [
    (['bag', 'info', '/nonexistent/x.mcap'], ['FILE', '/nonexistent/x.mcap', 'does not exist']),
    (['bag', 'info', __file__], ['FILE', 'not an MCAP file']),
    (['bag', 'recover', '/nonexistent/x.mcap', 'y.mcap'], ['input', 'does not exist']),
    (['estimate', __file__], ['FILE', 'not an MCAP file']),
    (['compare', '/nonexistent/x.mcap'], ['file', 'does not exist']),
])
def test_bad_input_names_the_argument(argv, words, capsys):
    from adl_slew.tools.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f'adl-slew {argv[0]}: error: ')
    for word in words:
        assert word in err


def test_bad_estimator_and_same_recover_output_are_refused(runs, capsys, tmp_path):
    from adl_slew.tools.cli import main

    _, path = runs['adl']
    assert main(['estimate', str(path), '--estimator', 'nope']) == 2
    err = capsys.readouterr().err
    assert "--estimator = 'nope'" in err and 'etfe' in err and 'model_fit' in err
    assert main(['bag', 'recover', str(path), str(path)]) == 2
    assert 'is the input' in capsys.readouterr().err
    assert main(['compare', str(tmp_path)]) == 2
    assert 'holds no .mcap file' in capsys.readouterr().err
    assert bag.main(['info', str(path), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['complete'] and info['run']['seed'] == SEED
    assert info['run']['plant_ei_scale'] == pytest.approx(1.2)
    assert Path(info['file']) == path
