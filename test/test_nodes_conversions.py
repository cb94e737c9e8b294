"""Message conversions of the nodes: the raw CDR paths against rclpy's own serialization,
the ADC inverse, JSON key/values, and the MCAP schema texts (no ROS graph needed)."""
import math
import random

import numpy as np
import pytest

pytest.importorskip('rclpy')

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from adl_slew.core.estimators import FrequencyEstimate  # noqa: E402
from adl_slew.core.params import load_config  # noqa: E402
from adl_slew.core.sensors import Daq, adc_code  # noqa: E402
from adl_slew import contract  # noqa: E402
from adl_slew.nodes import conversions  # noqa: E402
from adl_slew.contract import header_stamp_ns  # noqa: E402
from adl_slew.recording.mcap_files import message_definition, type_hash  # noqa: E402

CFG = load_config()


def _random_joint_state(rng: random.Random):
    names = [''.join(rng.choice('abz_') for _ in range(rng.randint(0, 9)))
             for _ in range(rng.randint(0, 4))]
    fields = [[rng.uniform(-1e3, 1e3) for _ in range(rng.choice([0, len(names)]))]
              for _ in range(3)]
    frame = ''.join(rng.choice('xyz') for _ in range(rng.randint(0, 7)))
    return rng.randint(0, 2 ** 40), names, fields, frame


def test_joint_state_cdr_both_ways_against_rclpy():
    rng = random.Random(7)
    for _ in range(200):
        stamp, names, (pos, vel, eff), frame = _random_joint_state(rng)
        data = contract.joint_state_cdr(stamp, names, pos, vel, eff, frame)
        msg = JointState(name=names, position=pos, velocity=vel, effort=eff)
        msg.header.stamp = conversions.to_time(stamp)
        msg.header.frame_id = frame
        assert deserialize_message(data, JointState) == msg
        assert conversions.read_joint_state_cdr(serialize_message(msg)) == (
            stamp, names, tuple(pos), tuple(vel), tuple(eff))


def test_plan_cdr_both_ways_against_rclpy():
    """A torque plan as trajectory_msgs/JointTrajectory: rclpy reads the contract's bytes as the
    message the contract documents, and the contract reads rclpy's bytes back to the plan."""
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    from adl_slew.core.plan import TorquePlan

    plan = TorquePlan((0, 116, 223, 1452), (0.15, 0.075, 0.0, -0.0375))
    origin = 2 ** 40 + 7_000_000
    data = contract.plan_cdr(origin, plan, 1000.0, '0123456789abcdef')
    msg = JointTrajectory(joint_names=[contract.HUB_JOINT])
    msg.header.stamp = conversions.to_time(origin)
    msg.header.frame_id = '0123456789abcdef'
    for k, torque in zip(plan.samples, plan.torque_n_m):
        point = JointTrajectoryPoint(effort=[torque])
        point.time_from_start.sec, point.time_from_start.nanosec = divmod(k * 1_000_000,
                                                                          1_000_000_000)
        msg.points.append(point)
    assert deserialize_message(data, JointTrajectory) == msg
    read = conversions.read_plan_cdr(serialize_message(msg))
    assert read == contract.read_plan_cdr(data)
    # On a driver whose sample 0 is 5 ms before the plan's, every point is 5 samples later.
    assert contract.plan_from_message(read, origin - 5_000_000, 1000.0) == TorquePlan(
        (5, 121, 228, 1457), plan.torque_n_m)
    assert header_stamp_ns(data) == origin
    assert conversions.read_time_cdr(contract.time_cdr(origin)) == origin


@pytest.mark.parametrize('change, match', [
    (lambda m: setattr(m, 'joint_names', ['elbow']), 'joint_names'),
    (lambda m: m.points.clear(), 'no point'),
    (lambda m: setattr(m.points[0], 'effort', [0.1, 0.2]), '2 efforts'),
    (lambda m: setattr(m.points[0].time_from_start, 'nanosec', 500_000), 'sample grid'),
])
def test_a_plan_message_off_the_contract_is_refused_by_name(change, match):
    from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

    msg = JointTrajectory(joint_names=[contract.HUB_JOINT],
                          points=[JointTrajectoryPoint(effort=[0.1])])
    change(msg)
    with pytest.raises(ValueError, match=match):
        contract.plan_from_message(conversions.read_plan_cdr(serialize_message(msg)), 0,
                                   1000.0)


def test_diagnostic_array_cdr_both_ways_against_rclpy():
    """The ROS-free DiagnosticArray bytes (offline bags) equal rclpy's message, both ways."""
    from diagnostic_msgs.msg import DiagnosticArray

    cases = [(0, 'estimate', {}, contract.LEVEL_OK, ''),
             (2 ** 40 + 3, 'controller/status',
              {'state': 'done', 'x': 0.1, 'flags': ['a', 'b'], 'none': None},
              contract.LEVEL_WARN, 'done, phase done'),
             (7, 'e', {'msg': 'naïve'}, contract.LEVEL_ERROR, 'ünïcode')]
    for stamp, name, values, level, message in cases:
        data = contract.diagnostic_array_cdr(stamp, name, values, level, message)
        msg = conversions.diagnostic_array(stamp, name, values, bytes([level]), message)
        assert deserialize_message(data, DiagnosticArray) == msg
        got_stamp, statuses = contract.read_diagnostic_array_cdr(serialize_message(msg))
        assert got_stamp == stamp
        assert statuses == [(level, name, message, 'adl_slew', values)]
    with pytest.raises(ValueError, match='DiagnosticArray'):
        contract.read_diagnostic_array_cdr(data[:-3])


def test_sample_messages_round_trip():
    data = contract.joint_state_values_cdr(5_000_000, 0.5, -0.25, 0.0123, 0.15)
    expected = (5_000_000, 0.5, -0.25, 0.0123, 0.15)
    assert conversions.read_joint_state_values_cdr(data) == expected
    stamp, angle, rate, moment, torque = conversions.read_joint_state_values_cdr(
        contract.joint_state_values_cdr(1, 0.1, 0.2, 0.3))
    assert (stamp, angle, rate, moment) == (1, 0.1, 0.2, 0.3) and math.isnan(torque)
    assert conversions.read_daq_raw_cdr(contract.daq_raw_cdr(9, -123456, 1.25, 0.15)) == (
        9, -123456, 1.25, 0.15)
    # A DAQ that does not report the applied torque (two channels): NaN.
    two = contract.joint_state_cdr(3, ['hub_encoder_counts', 'root_gauge_v'], [7.0, 0.5])
    assert math.isnan(conversions.read_daq_raw_cdr(two)[3])


def test_daq_raw_rejects_missing_channel_and_fractional_counts():
    data = contract.joint_state_cdr(0, ['hub_encoder_counts'], [3.0])
    with pytest.raises(ValueError, match='root_gauge_v'):
        conversions.read_daq_raw_cdr(data)
    fractional = contract.joint_state_cdr(0, ['hub_encoder_counts', 'root_gauge_v'],
                                             [0.5, 0.0])
    with pytest.raises(ValueError, match='not an integer'):
        conversions.read_daq_raw_cdr(fractional)


def test_adc_code_inverts_the_daq_coding_for_every_code():
    sensors = CFG.sensors
    lsb = (sensors.adc_max_v - sensors.adc_min_v) / 2 ** sensors.adc_bits
    codes = np.arange(2 ** sensors.adc_bits)
    volts = sensors.adc_min_v + codes * lsb
    assert [adc_code(float(v), sensors) for v in volts] == codes.tolist()
    # And what the DAQ really publishes maps back to its codes.
    raw = Daq(sensors, seed=1).sample(np.linspace(-0.1, 0.1, 501), np.zeros(501))
    assert [adc_code(float(v), sensors) for v in raw.gauge_v] == \
        raw.adc_code.tolist()


def test_diagnostic_values_round_trip_exactly():
    values = {'a': 0.1 + 0.2, 'b': None, 'c': [1.0, float('inf')], 'd': np.arange(3),
              'e': np.float64(7.25), 'f': 'text', 'g': float('nan'), 'h': (1, 2)}
    back = conversions.diagnostic_values(conversions.diagnostic_array(1, 'x', values))
    assert back['a'] == 0.1 + 0.2 and back['b'] is None and back['c'] == [1.0, math.inf]
    assert back['d'] == [0, 1, 2] and back['e'] == 7.25 and back['f'] == 'text'
    assert math.isnan(back['g']) and back['h'] == [1, 2]


def test_estimate_round_trip():
    estimate = FrequencyEstimate('model_fit', 7.123456789012345, 41.8, 0.0123, 117)
    values = contract.estimate_values(estimate)
    assert contract.estimate_from_values(conversions.diagnostic_values(
        conversions.diagnostic_array(0, 'estimate', values))) == estimate
    no_gain = FrequencyEstimate('etfe', 7.0, 41.0, None, 99)
    assert contract.estimate_from_values(contract.estimate_values(no_gain)) == no_gain


@pytest.mark.parametrize('entry', contract.RECORDED + (contract.CLOCK_TOPIC,),
                         ids=lambda e: e.name)
def test_message_definitions_are_complete(entry):
    rosbags_typesys = pytest.importorskip('rosbags.typesys')
    text = message_definition(entry.type_name)
    types = rosbags_typesys.get_types_from_msg(text, entry.type_name)
    # Every nested type is defined in the text (rosbag2's concatenated layout).
    for dependency in text.split('\nMSG: ')[1:]:
        assert dependency.split('\n')[0].count('/') == 1
    assert entry.type_name in types
    assert type_hash(entry.type_name).startswith('RIHS01_')
