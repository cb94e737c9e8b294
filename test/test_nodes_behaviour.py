"""The nodes in one process (private rclpy context, isolated domain): plant_sim and
sensor_publisher reproduce the core DAQ and calibration sample for sample; the controller
runs the core generator in lockstep; the recorder writes an MCAP that rosbags and mcap read."""
import dataclasses
import json
import time
from unittest import mock

import numpy as np
import pytest

rclpy = pytest.importorskip('rclpy')
pytest.importorskip('mcap_ros2')

from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from adl_slew.core.controllers import make_controller  # noqa: E402
from adl_slew.core.params import load_config  # noqa: E402
from adl_slew.core.plant import Plant, modal_model  # noqa: E402
from adl_slew.core.sensors import Daq, SensorProcessor  # noqa: E402
from adl_slew.core.simulate import simulate  # noqa: E402
from adl_slew import contract  # noqa: E402
from adl_slew.nodes import conversions, ros_qos  # noqa: E402
from adl_slew.nodes.adl_controller import AdlControllerNode  # noqa: E402
from adl_slew.nodes.etfe_estimator import EtfeEstimator  # noqa: E402
from adl_slew.nodes.plant_sim import PlantSim  # noqa: E402
from adl_slew.nodes.recorder import Recorder  # noqa: E402
from adl_slew.nodes.sensor_publisher import SensorPublisher  # noqa: E402
from adl_slew.recording.mcap_files import read_recording, recover_file  # noqa: E402

CFG = load_config()
SEED = 5


class Graph:
    """Nodes in one executor, spun in this thread until a condition holds."""

    def __init__(self, context):
        from rclpy.experimental import EventsExecutor

        self.context = context
        self.executor = EventsExecutor(context=context)
        self.nodes = []

    def add(self, cls, **params):
        values = {f'{g}.{k}': v for g, d in CFG.to_dict().items() if g in cls.groups
                  for k, v in d.items()}
        values.update(params)
        node = cls(context=self.context, parameter_overrides=[
            Parameter(name, value=value) for name, value in values.items()])
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def plain_node(self, name):
        node = rclpy.create_node(name, context=self.context)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin_until(self, condition, timeout_s=60.0):
        deadline = time.monotonic() + timeout_s
        while not condition():
            assert time.monotonic() < deadline, 'condition not reached in time'
            self.executor.spin_once(timeout_sec=0.05)

    def close(self):
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        # Without this the events executor keeps the nodes alive in DDS (another rig on the
        # domain for a later bringup's one-rig check).
        self.executor.shutdown()


@pytest.fixture
def graph(context):
    g = Graph(context)
    yield g
    g.close()


def test_plant_executes_a_plan_and_sensors_reproduce_the_core_sample_for_sample(graph):
    """A plan and its horizon published by hand: the plant executes the plan's torque on its
    own sample clock, and the DAQ, the ground truth and the sensors are the core's."""
    from adl_slew.core.plan import TorquePlan

    plant = graph.add(PlantSim, mode='lockstep', seed=SEED, settle_on_arm=False)
    graph.add(SensorPublisher)
    probe = graph.plain_node('probe')
    n = 300
    plan = TorquePlan((0, n // 2, n), (0.15, -0.15, 0.0))
    torque = np.array([plan.value_at(k) for k in range(n)])
    got = {'raw': [], 'truth': [], 'meas': []}
    plans = probe.create_publisher(ros_qos.msg_type(contract.TORQUE_PLAN),
                                   contract.TORQUE_PLAN.name,
                                   ros_qos.profile(contract.TORQUE_PLAN))
    final = probe.create_publisher(ros_qos.msg_type(contract.FINAL_UNTIL),
                                   contract.FINAL_UNTIL.name, ros_qos.STREAM)
    for key, name, callback in [
            ('raw', 'daq/raw', lambda d: got['raw'].append(conversions.read_daq_raw_cdr(d))),
            ('truth', 'ground_truth/joint_states',
             lambda d: got['truth'].append(conversions.read_joint_state_values_cdr(d))),
            ('meas', 'sensors/joint_states',
             lambda d: got['meas'].append(conversions.read_joint_state_values_cdr(d)))]:
        probe.create_subscription(JointState, name, callback, ros_qos.STREAM, raw=True)
    graph.spin_until(lambda: plans.get_subscription_count() >= 1
                     and final.get_subscription_count() >= 1
                     and plant._raw_pub.get_subscription_count() >= 2)
    arming_id = _arm(graph, probe)['arming_id']
    plans.publish(contract.plan_cdr(0, plan, 1000.0, arming_id))
    graph.spin_until(lambda: plant.plans.counts['revisions'] == 1)
    final.publish(conversions.to_time(n * 1_000_000))
    graph.spin_until(lambda: len(got['truth']) >= n and len(got['meas']) >= n)
    for _ in range(20):
        graph.executor.spin_once(timeout_sec=0.01)
    assert len(got['truth']) == n  # the plant stops where the plan is final

    sim = Plant(CFG.plant, CFG.maneuver.dt_s)
    daq = Daq(CFG.sensors, SEED)
    processor = SensorProcessor(CFG.sensors, CFG.maneuver.dt_s)
    for k in range(n):
        out = sim.outputs(sim.state)
        raw = daq.sample(np.array([out.root_moment_n_m]), np.array([out.hub_angle_rad]))
        meas = processor.process(raw.adc_code, raw.encoder_counts)
        stamp = k * 1_000_000
        assert got['raw'][k] == (stamp, int(raw.encoder_counts[0]), float(raw.gauge_v[0]),
                                 torque[k])
        assert got['meas'][k] == (stamp, float(meas.hub_angle_rad[0]),
                                  float(meas.hub_rate_rad_s[0]),
                                  float(meas.root_moment_n_m[0]), torque[k])
        assert got['truth'][k][0] == stamp and got['truth'][k][4] == torque[k]
        np.testing.assert_allclose(got['truth'][k][1:4], [out.hub_angle_rad,
                                                          out.hub_rate_rad_s,
                                                          out.root_moment_n_m],
                                   rtol=0, atol=1e-12)
        sim.advance(float(torque[k]), 1)


def _call(graph, client):
    graph.spin_until(client.service_is_ready)
    reply = client.call_async(Trigger.Request())
    graph.spin_until(reply.done)
    return reply.result()


def _arm(graph, node, expect=True):
    """Arm the driver from ``node``; the decoded reply (or the refusal's message)."""
    client = getattr(node, '_arm_client', None) or node.create_client(
        Trigger, contract.ARM_SERVICE)
    node._arm_client = client
    reply = _call(graph, client)
    assert reply.success == expect, reply.message
    return json.loads(reply.message) if reply.success else reply.message


def test_the_driver_executes_only_the_armed_plans_and_holds_its_hard_limits(graph):
    """Plans before an arming, with another id, replayed after their maneuver ended or beyond
    the torque limit are refused and counted; a second arming while armed is refused; a hub
    rate beyond the driver's limit turns the torque off and ends the arming."""
    from adl_slew.core.plan import TorquePlan

    plant = graph.add(PlantSim, mode='lockstep', seed=SEED, hub_rate_max_rad_s=0.05,
                      settle_on_arm=False)
    probe = graph.plain_node('probe')
    plans = probe.create_publisher(ros_qos.msg_type(contract.TORQUE_PLAN),
                                   contract.TORQUE_PLAN.name,
                                   ros_qos.profile(contract.TORQUE_PLAN))
    final = probe.create_publisher(ros_qos.msg_type(contract.FINAL_UNTIL),
                                   contract.FINAL_UNTIL.name, ros_qos.STREAM)
    graph.spin_until(lambda: plans.get_subscription_count() >= 1
                     and final.get_subscription_count() >= 1)
    plan = TorquePlan((0, 100, 200), (0.15, -0.15, 0.0))

    def send(arming_id, p=plan, origin=0):
        before = sum(plant.plans.counts[k] for k in ('revisions', 'refused'))
        plans.publish(contract.plan_cdr(origin, p, 1000.0, arming_id))
        graph.spin_until(lambda: sum(plant.plans.counts[k] for k in ('revisions', 'refused'))
                         > before)

    send('')                                   # nobody armed the driver
    assert plant.gate.counts['not_armed'] == 1 and plant.plans.counts['revisions'] == 0
    armed = _arm(graph, probe)
    assert armed['next_sample'] == 0 and armed['limits']['hub_rate_max_rad_s'] == 0.05
    assert 'armed' in _arm(graph, probe, expect=False)
    send('0123456789abcdef')                   # another controller's id
    assert plant.gate.counts['foreign'] == 1
    send(armed['arming_id'], TorquePlan((0, 200), (0.2, 0.0)))  # above the torque limit
    assert plant.plans.counts['refused'] == 3 and plant.gate.state == 'armed'
    send(armed['arming_id'])
    assert plant.plans.counts['revisions'] == 1 and plant.gate.state == 'executing'
    final.publish(conversions.to_time(400 * 1_000_000))
    # 0.15 N m speeds the hub past 0.05 rad/s within ~40 samples: torque off, arming over.
    graph.spin_until(lambda: plant.gate.state == 'idle' and plant.k >= 400)
    assert plant.gate.ended == 'hard_limit' and plant.gate.counts['limit_trips'] == 1
    trip = plant.hard_limit['sample']
    assert 0 < trip < 100 and 'hub rate' in plant.hard_limit['reason']
    assert all(plant.plans.torque_at(k) == 0.0 for k in range(trip + 1, 400))
    send(armed['arming_id'], TorquePlan((400, 500), (0.15, 0.0)))  # a replay of that id
    assert plant.gate.counts['not_armed'] == 2
    again = _arm(graph, probe)
    assert again['arming_id'] != armed['arming_id'] and again['next_sample'] == 400
    stop = _call(graph, probe.create_client(Trigger, contract.STOP_SERVICE))
    assert stop.success and plant.gate.state == 'idle' and plant.gate.ended == 'stopped'
    assert plant.plans.counts['revisions'] == 1


def _lockstep_graph(graph, controller, plant_params=None, seed=SEED, **extra):
    """plant_sim, sensor_publisher, etfe_estimator and adl_controller in lockstep, connected;
    (controller node, ~/start client, ground-truth list of (stamp, torque))."""
    params = {'maneuver.residual_window_s': 0.05}
    graph.add(PlantSim, mode='lockstep', seed=seed, **params, **(plant_params or {}))
    params['use_sim_time'] = True
    graph.add(SensorPublisher, **params)
    graph.add(EtfeEstimator, **params)
    ctl = graph.add(AdlControllerNode, controller_name=controller, **params, **extra)
    probe = graph.plain_node('probe')
    truth = []
    probe.create_subscription(
        JointState, contract.GROUND_TRUTH.name,
        lambda d: truth.append(conversions.read_joint_state_values_cdr(d)[::4]),
        ros_qos.STREAM, raw=True)
    client = probe.create_client(Trigger, 'adl_controller/start')
    expected = contract.expected_matches(contract.NODES, recording=False)
    graph.spin_until(lambda: client.service_is_ready() and all(
        node._endpoints[key]() >= want for node in graph.nodes[:4]
        for key, want in expected[node.get_name()].items()))
    return ctl, client, truth


def _maneuver(graph, ctl, client, truth, refuse_second=False):
    """Start one maneuver and wait for it: the torque the plant applied over it."""
    reply = client.call_async(Trigger.Request())
    graph.spin_until(reply.done)
    assert reply.result().success, reply.result().message
    if refuse_second:
        again = client.call_async(Trigger.Request())
        graph.spin_until(again.done)
        assert not again.result().success and 'already' in again.result().message
    graph.spin_until(lambda: ctl.state in ('done', 'aborted', 'refused'))
    assert ctl.state == 'done', ctl.run.reason
    start, n = ctl.run.start_ns, ctl.run.k_stop
    graph.spin_until(lambda: sum(1 for stamp, _ in truth if stamp >= start) >= n)
    window = sorted((stamp, t) for stamp, t in truth if start <= stamp)[:n]
    assert [stamp for stamp, _ in window] == [start + k * 1_000_000 for k in range(n)]
    return np.array([t for _, t in window])


def _run_loop(graph, controller, **extra):
    ctl, client, truth = _lockstep_graph(graph, controller, **extra)
    return ctl, _maneuver(graph, ctl, client, truth, refuse_second=True)


def test_controller_commands_the_core_generator_in_lockstep(graph):
    ctl, torque = _run_loop(graph, 'dl')
    expected = make_controller('dl', CFG, modal_model(CFG.plant)).torque_n_m
    residual = int(round(0.05 * CFG.maneuver.sample_rate_hz))
    assert ctl.run.k_stop == expected.size + residual
    np.testing.assert_array_equal(torque, np.concatenate([expected, np.zeros(residual)]))
    assert ctl.run.status().finished


def test_adl_loop_in_one_process_equals_the_offline_simulation(graph):
    ctl, torque = _run_loop(graph, 'adl')
    cfg = dataclasses.replace(CFG, maneuver=dataclasses.replace(CFG.maneuver,
                                                                residual_window_s=0.05))
    offline = simulate(cfg, 'adl', seed=SEED)
    status = ctl.run.status()
    assert status.switch_times_s == offline.status.switch_times_s
    assert status.flags == offline.status.flags
    np.testing.assert_array_equal(torque, offline.torque_n_m)
    assert [e.omega_1_rad_s for e in ctl.run.applied][0] == offline.estimate.omega_1_rad_s


def test_a_limit_within_the_gauge_noise_is_warned_unverified_as_offline(graph):
    # Hub inertia x 0.8, seed 2: 0.9 % over the allowable level, within the gauge noise.
    plant = CFG.plant.with_changes(hub_inertia_scale=0.8)
    ctl, client, truth = _lockstep_graph(
        graph, 'adl', {'plant.hub_inertia_kg_m2': plant.hub_inertia_kg_m2}, seed=2)
    with mock.patch.object(ctl.log, 'warning', wraps=ctl.log.warning) as warning:
        torque = _maneuver(graph, ctl, client, truth)
    cfg = dataclasses.replace(CFG, maneuver=dataclasses.replace(CFG.maneuver,
                                                                residual_window_s=0.05))
    offline = simulate(cfg, 'adl', plant=plant, seed=2)
    status = ctl.run.status()
    assert status.flags == offline.status.flags
    assert 'limit_unverified' in status.flags and 'limit_exceeded' not in status.flags
    np.testing.assert_array_equal(torque, offline.torque_n_m)
    told = [c.args[0] for c in warning.call_args_list if 'limit_unverified' in c.args[0]]
    assert len(told) == 1 and f'at sample {ctl.run.limit.unverified_at} ' in told[0], told


def test_three_lockstep_maneuvers_in_a_row_each_equal_the_offline_simulation(graph):
    """One running graph, three ADL maneuvers: each arms the driver anew (its own id), starts
    where the last one left the hub (the simulator settles the beam and restarts the noise at
    each arming) and equals the offline simulation; the hub ends 60 deg further each time."""
    ctl, client, truth = _lockstep_graph(graph, 'adl')
    cfg = dataclasses.replace(CFG, maneuver=dataclasses.replace(CFG.maneuver,
                                                                residual_window_s=0.05))
    offline = simulate(cfg, 'adl', seed=SEED)
    ids, starts = [], []
    for _ in range(3):
        torque = _maneuver(graph, ctl, client, truth)
        status = ctl.run.status()
        assert status.switch_times_s == offline.status.switch_times_s
        assert status.flags == offline.status.flags
        np.testing.assert_array_equal(torque, offline.torque_n_m)
        ids.append(ctl.run.arming_id)
        starts.append(ctl.run.angle_start_rad)
    assert len(set(ids)) == 3
    # Each maneuver moves the hub as far as the offline one (whose own final error, up to a
    # few mrad over seeds, is the controller's, not the graph's): to a few encoder counts.
    count_rad = 2.0 * np.pi / CFG.sensors.encoder_counts_per_rev
    np.testing.assert_allclose(np.diff(starts), offline.hub_angle_rad[-1], atol=5 * count_rad)
    np.testing.assert_allclose(np.diff(starts), CFG.maneuver.slew_angle_rad, atol=0.01)
    plant = graph.nodes[0]
    assert plant.gate.counts['armings'] == 3 and plant.gate.counts['completed'] == 3
    assert plant.plans.counts['refused'] == 0


def test_recorder_writes_a_rosbag2_readable_mcap(graph, tmp_path):
    path = tmp_path / 'rec.mcap'
    recorder = graph.add(Recorder, output_path=str(path))
    probe = graph.plain_node('probe')
    pubs = {e.name: probe.create_publisher(ros_qos.msg_type(e), e.name, ros_qos.profile(e))
            for e in (contract.GROUND_TRUTH, contract.TORQUE_PLAN, contract.STATUS)}
    graph.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs.values()))
    n = 50
    for k in range(n):
        pubs[contract.GROUND_TRUTH.name].publish(contract.joint_state_values_cdr(
            k * 1_000_000, 0.01 * k, 0.1, 0.001 * k, 0.15))
    from adl_slew.core.plan import TorquePlan
    pubs[contract.TORQUE_PLAN.name].publish(contract.plan_cdr(
        0, TorquePlan((0, n), (0.15, 0.0)), 1000.0))
    pubs[contract.STATUS.name].publish(conversions.diagnostic_array(
        0, 'controller/status', {'state': 'done', 'samples': n}))
    graph.spin_until(lambda: recorder.node_status.get('count torque_plan') == 1
                     and recorder.node_status.get('count ground_truth/joint_states') == n
                     and recorder.node_status['last_status_state'] == 'done')
    graph.executor.remove_node(recorder)
    graph.nodes.remove(recorder)
    recorder.destroy_node()

    rec = read_recording(path)
    np.testing.assert_array_equal(rec.ground_truth['stamp_ns'], np.arange(n) * 1_000_000)
    np.testing.assert_allclose(rec.ground_truth['root_moment_n_m'], 0.001 * np.arange(n))
    assert rec.status[-1]['state'] == 'done'

    from mcap.reader import make_reader
    with open(path, 'rb') as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == 'ros2'
        summary = reader.get_summary()
        assert summary.statistics.message_count >= n + 2
        schemas = {s.name: s for s in summary.schemas.values()}
        assert schemas['sensor_msgs/msg/JointState'].encoding == 'ros2msg'
        assert b'MSG: std_msgs/Header' in schemas['sensor_msgs/msg/JointState'].data
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            assert channel.metadata['topic_type_hash'].startswith('RIHS01_')
            assert 'reliability: reliable' in channel.metadata['offered_qos_profiles']

    rosbags_reader = pytest.importorskip('rosbags.rosbag2')
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    with rosbags_reader.Reader(path) as bag:
        topics = {c.topic: c.msgtype for c in bag.connections}
        assert topics['/torque_plan'] == 'trajectory_msgs/msg/JointTrajectory'
        plans = [store.deserialize_cdr(raw, c.msgtype)
                 for c, _, raw in bag.messages() if c.topic == '/torque_plan']
        assert [[p.effort[0] for p in plan.points] for plan in plans] == [[0.15, 0.0]]
        assert plans[0].points[1].time_from_start.nanosec == n * 1_000_000

    # A recorder killed before it finishes leaves no footer; the flushed chunks are kept.
    truncated = tmp_path / 'killed.mcap'
    truncated.write_bytes(path.read_bytes()[:-200])
    assert recover_file(truncated, tmp_path / 'repaired.mcap').messages > 0
    assert read_recording(tmp_path / 'repaired.mcap').ground_truth['stamp_ns'].size > 0


def test_an_abort_in_every_adl_phase_stops_the_driver_and_the_next_maneuver_is_whole(graph):
    """Lockstep: aborted in each phase of the slew, the controller stops the driver (torque
    zero from the next sample, the arming over) and says why; a fresh start after the last
    abort gives the offline simulation's maneuver."""
    from adl_slew.core.controllers import ADL_PHASES

    ctl, client, truth = _lockstep_graph(graph, 'adl')
    plant = graph.nodes[0]
    abort = graph.nodes[-1].create_client(Trigger, 'adl_controller/abort')
    assert not _call(graph, abort).success                  # nothing to abort yet
    seen = []
    for phase in ADL_PHASES[:-1]:
        reply = client.call_async(Trigger.Request())
        graph.spin_until(reply.done)
        assert reply.result().success, reply.result().message
        graph.spin_until(lambda: ctl.state == 'done' or (
            ctl.state == 'running' and ctl.run.ctrl.status().phase == phase))
        assert ctl.state == 'running', f'{phase}: the maneuver ended before it'
        seen.append(ctl.run.ctrl.status().phase)
        assert _call(graph, abort).success
        graph.spin_until(lambda: plant.gate.state == 'idle')
        assert ctl.state == 'aborted' and 'abort' in ctl.run.reason
        # In the last phases the lockstep plant may have run out the plan before the stop:
        # once the generator has decided everything the plan is final to its end.
        assert plant.gate.ended == 'stopped' or phase in ('coast_2', 'decel')
        assert plant.gate.ended in ('stopped', 'completed')
        stop = plant.k
        assert all(plant.plans.torque_at(k) == 0.0 for k in range(stop, stop + 5000))
    assert seen == list(ADL_PHASES[:-1])
    torque = _maneuver(graph, ctl, client, truth)
    cfg = dataclasses.replace(CFG, maneuver=dataclasses.replace(CFG.maneuver,
                                                                residual_window_s=0.05))
    np.testing.assert_array_equal(torque, simulate(cfg, 'adl', seed=SEED).torque_n_m)
    assert plant.gate.counts['stopped'] + plant.gate.counts['completed'] == len(seen) + 1


def test_three_realtime_maneuvers_in_a_row_on_one_graph(graph):
    """Real time, one running graph: three ADL maneuvers, each arming the driver anew, each
    done with the hub 60 deg further on; what is asserted does not depend on the load (the
    states, the counts, the final angles within the slew tolerance)."""
    params = {'maneuver.residual_window_s': 0.05}
    plant = graph.add(PlantSim, mode='realtime', seed=SEED, **params)
    graph.add(SensorPublisher, **params)
    estimator = graph.add(EtfeEstimator, **params)
    ctl = graph.add(AdlControllerNode, controller_name='adl', **params)
    probe = graph.plain_node('probe')
    client = probe.create_client(Trigger, 'adl_controller/start')
    expected = contract.expected_matches(contract.NODES, recording=False, lockstep=False)
    graph.spin_until(lambda: client.service_is_ready() and all(
        node._endpoints[key]() >= want for node in graph.nodes[:4]
        for key, want in expected[node.get_name()].items()))
    ids, starts, ends = [], [], []
    for _ in range(3):
        # The estimator listens again once the last maneuver is done (real time).
        graph.spin_until(lambda: estimator._streams and all(
            sub.get_publisher_count() >= 1 for _, sub in estimator._streams))
        reply = _call(graph, client)
        assert reply.success, reply.message
        graph.spin_until(lambda: ctl.state in ('done', 'aborted', 'refused'), 120.0)
        assert ctl.state == 'done', ctl.run.reason
        ids.append(ctl.run.arming_id)
        starts.append(ctl.run.angle_start_rad)
        graph.spin_until(lambda: plant.gate.state == 'idle')
        ends.append(plant.tape.peek().hub_angle_rad)
    assert len(set(ids)) == 3
    slew = CFG.maneuver.slew_angle_rad
    np.testing.assert_allclose(np.array(ends) - np.array(starts), slew, atol=0.05)
    np.testing.assert_allclose(np.diff(starts), slew, atol=0.05)
    assert plant.gate.counts['armings'] == 3 and plant.gate.counts['completed'] == 3
    assert plant.plans.counts['refused'] == 0


def test_values_the_rig_cannot_hold_are_refused_at_arming_and_the_record_holds_the_used(graph):
    """Live parameter changes apply to the next maneuver and are checked against the
    driver's limits when it arms: an allowable level above the rig's and a slew beyond the
    hub angle envelope are refused by name (the driver disarmed again); a maneuver started
    before a change keeps the values it started with, which its status records."""
    from rclpy.parameter import Parameter as P

    ctl, client, truth = _lockstep_graph(graph, 'bang_bang', {'hub_angle_max_rad': 3.0})
    plant = graph.nodes[0]

    def start_refused(name, value, words):
        assert ctl.set_parameters([P(name, value=value)])[0].successful
        assert _call(graph, client).success
        graph.spin_until(lambda: ctl.state in ('refused', 'done', 'aborted'))
        assert ctl.state == 'refused' and words in ctl.run.reason, ctl.run.reason
        graph.spin_until(lambda: plant.gate.state == 'idle')
        assert plant.gate.ended == 'stopped'

    start_refused('controller.allowable_root_moment_n_m', 1e9, 'root_moment_max_n_m')
    assert ctl.set_parameters([P('controller.allowable_root_moment_n_m',
                                 value=CFG.controller.allowable_root_moment_n_m)])[0].successful
    start_refused('maneuver.slew_angle_deg', 200.0, 'envelope')
    assert ctl.set_parameters([P('maneuver.slew_angle_deg', value=60.0)])[0].successful
    assert _call(graph, client).success
    graph.spin_until(lambda: ctl.state == 'running')
    # Set while it runs: the run keeps 60 deg, its record says so.
    assert ctl.set_parameters([P('maneuver.slew_angle_deg', value=30.0)])[0].successful
    graph.spin_until(lambda: ctl.state == 'done')
    values = ctl._status_values(ctl.run.status())
    assert values['run_config']['slew_angle_deg'] == 60.0
    assert plant.gate.counts['completed'] == 1 and plant.plans.counts['refused'] == 0


def test_a_flood_of_foreign_plans_at_any_stamp_never_moves_the_hub(graph):
    """2000 plans from a publisher that did not arm the driver (no id, a forged id, any
    stamp from 0 to far future, NaN torque), published as fast as rclpy goes, while the
    driver is idle and while another arming runs: every one refused and counted, the applied
    torque zero throughout."""
    from adl_slew.core.plan import TorquePlan

    plant = graph.add(PlantSim, mode='lockstep', seed=SEED, settle_on_arm=False)
    probe = graph.plain_node('rogue')
    plans = probe.create_publisher(ros_qos.msg_type(contract.TORQUE_PLAN),
                                   contract.TORQUE_PLAN.name,
                                   ros_qos.qos_profile(contract.QOS['plan'], depth=5000))
    final = probe.create_publisher(ros_qos.msg_type(contract.FINAL_UNTIL),
                                   contract.FINAL_UNTIL.name, ros_qos.STREAM)
    torque = []
    probe.create_subscription(
        JointState, contract.DAQ_RAW.name,
        lambda d: torque.append(conversions.read_daq_raw_cdr(d)[3]), ros_qos.STREAM, raw=True)
    graph.spin_until(lambda: plans.get_subscription_count() >= 1
                     and final.get_subscription_count() >= 1)
    rng = np.random.default_rng(0)
    sent = 0
    for phase in ('idle', 'armed'):
        if phase == 'armed':
            armed = _arm(graph, probe)
            assert armed['arming_id']
        for i in range(1000):
            origin = int(rng.choice([0, 10 ** 9, 2 ** 60, int(rng.integers(0, 2 ** 40))]))
            first = int(rng.integers(0, 5000))
            value = float(rng.choice([0.1, -0.15, float('nan')]))
            arming = ['', 'f' * 16, 'deadbeefdeadbeef'][i % 3]
            plans.publish(contract.plan_cdr(origin, TorquePlan((first, first + 50),
                                                               (value, 0.0)), 1000.0, arming))
            sent += 1
            if i % 100 == 0:
                graph.executor.spin_once(timeout_sec=0.0)
        final.publish(conversions.to_time((plant.k + 200) * 1_000_000))
        _quiet(graph, lambda: sum(plant.plans.counts.values()))
    graph.spin_until(lambda: len(torque) >= 400)
    taken = plant.plans.counts['refused']
    # The driver's reader keeps the last 100 plans: a flood faster than it takes them loses
    # some (without DDS Security a rogue can crowd the topic; it cannot move the hub).
    assert 0 < taken <= sent and plant.plans.counts['revisions'] == 0
    assert plant.gate.counts['not_armed'] > 0 and plant.gate.counts['foreign'] > 0
    assert set(torque) == {0.0}
    print(f'{sent} foreign plans sent, {taken} taken by the driver, all refused; '
          f'{len(torque)} samples at zero torque')


def _quiet(graph, value, quiet_s=1.0, timeout_s=120.0):
    """Spin until ``value()`` has not changed for ``quiet_s``."""
    deadline = time.monotonic() + timeout_s
    last, since = value(), time.monotonic()
    while time.monotonic() - since < quiet_s:
        assert time.monotonic() < deadline, 'still changing'
        graph.executor.spin_once(timeout_sec=0.05)
        now = value()
        if now != last:
            last, since = now, time.monotonic()


def test_a_late_status_of_an_earlier_maneuver_does_not_restart_the_estimator(graph):
    """The controller's status and the measurements are separate topics, delivered in no
    order with each other: an 'idle' stamped before the maneuver's sample 0 that arrives after
    the maneuver began (a replay, a loaded machine) is counted as stale and changes nothing
    (the estimator once published its t* estimate twice after one); a 'done' stamped after
    sample 0 ends the maneuver."""
    estimator = graph.add(EtfeEstimator)
    ms = 1_000_000
    t0 = time.time_ns()
    for k in range(50):
        estimator._on_measurement(contract.joint_state_values_cdr(
            t0 + k * ms, 0.0, 0.0, 1e-5 * k, CFG.plant.max_torque_n_m))
    assert estimator.start_ns == t0 and len(estimator.moment) == 50

    def status(stamp_ns, state):
        estimator._on_status(conversions.diagnostic_array(stamp_ns, 'adl_controller',
                                                          {'state': state}))

    for state in ('idle', 'done', 'aborted', 'refused'):
        status(t0 - ms, state)
    # Lockstep: the clock stands at 0 until sample 0, so 'idle' and sample 0 share a stamp.
    status(t0, 'idle')
    assert estimator.start_ns == t0 and len(estimator.moment) == 50
    assert estimator.node_status['stale_status'] == 5
    status(t0 + 60 * ms, 'done')
    assert estimator.start_ns is None and estimator.node_status['stale_status'] == 5
