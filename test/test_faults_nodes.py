"""Fault handling in the nodes, in one process (private context): rejection of NaN and spikes,
gap filling, stale samples, a clock jump back, parameter refusals."""
import math
import time

import pytest

rclpy = pytest.importorskip('rclpy')

from rclpy.parameter import Parameter  # noqa: E402

from adl_slew.core.params import load_config  # noqa: E402
from adl_slew import contract  # noqa: E402
from adl_slew.nodes import conversions, ros_qos  # noqa: E402

CFG = load_config()


def make(cls, context, **params):
    values = {f'{g}.{k}': v for g, d in CFG.to_dict().items() if g in cls.groups
              for k, v in d.items()}
    values.update(params)
    return cls(context=context, parameter_overrides=[Parameter(n, value=v)
                                                     for n, v in values.items()])


def test_sensor_publisher_holds_bad_gauge_readings_and_counts_gaps(context):
    from adl_slew.nodes.sensor_publisher import SensorPublisher

    node = make(SensorPublisher, context)
    sent = []
    node._pub.publish = sent.append  # capture instead of the network
    try:
        gain = CFG.sensors.gauge_gain_v_per_n_m
        lsb = 10.0 / 4096
        samples = [(k, 0.001 * gain) for k in range(5)] + [(5, math.nan), (6, 0.2 * gain),
                                                           (9, 0.001 * gain)]
        for k, volts in samples:
            node._on_raw(contract.daq_raw_cdr(k * 1_000_000, 0, volts, 0.0))
        moments = [conversions.read_joint_state_values_cdr(m)[3] for m in sent]
        assert len(moments) == 8
        assert all(abs(m - 0.001) <= lsb / gain for m in moments)  # NaN and spike held
        st = node.node_status
        assert st['rejected non_finite'] == 1 and st['rejected spike'] == 1
        assert st['input gaps'] == 1 and st['input missing'] == 2
    finally:
        node.destroy_node()


def test_drop_refused_in_lockstep(context):
    from adl_slew.nodes.plant_sim import PlantSim
    from adl_slew.nodes.sensor_publisher import SensorPublisher

    with pytest.raises(ValueError, match=r'fault_drop_ratio = 0.05 .*lockstep'):
        make(PlantSim, context, mode='lockstep', fault_drop_ratio=0.05)
    with pytest.raises(ValueError, match=r'fault_drop_ratio = 0.05 .*lockstep'):
        make(SensorPublisher, context, use_sim_time=True, fault_drop_ratio=0.05)


def test_controller_refuses_infeasible_trigger_for_adl(context):
    from adl_slew.nodes.adl_controller import AdlControllerNode

    with pytest.raises(ValueError, match=r'controller.trigger_fraction = 0.1 .*allowed range'):
        make(AdlControllerNode, context, mode='realtime', **{'controller.trigger_fraction': 0.1})
    node = make(AdlControllerNode, context, mode='realtime')
    try:
        result = node.set_parameters([Parameter('controller.trigger_fraction', value=0.12)])[0]
        assert not result.successful and 'controller.trigger_fraction' in result.reason
        result = node.set_parameters([Parameter('controller.dl_ratio', value=0.7)])[0]
        assert not result.successful and 'controller.dl_ratio' in result.reason
    finally:
        node.destroy_node()


class FakeDriver:
    """A driver/arm client whose reply comes at once (a controller tested without a driver)."""

    srv_name = 'driver/arm'

    def __init__(self, mode, max_torque_n_m):
        self.reply = {'arming_id': 'feedfacefeedface', 'mode': mode, 'next_sample': 0,
                      'next_sample_stamp_ns': 0, 'encoder_counts': 0, 'arm_timeout_s': 5.0,
                      'limits': {'max_torque_n_m': max_torque_n_m, 'hub_angle_min_rad': -7.0,
                                 'hub_angle_max_rad': 7.0, 'hub_rate_max_rad_s': 2.0,
                                 'root_moment_max_n_m': 1.0}}

    def service_is_ready(self):
        return True

    def call_async(self, request):
        import json

        from rclpy.task import Future
        from std_srvs.srv import Trigger
        future = Future()
        future.set_result(Trigger.Response(success=True, message=json.dumps(self.reply)))
        return future


def test_controller_fills_gaps_rejects_nan_ignores_stale_and_counts_clock_jumps(context):
    """Real-time controller fed by hand: a lost sample is filled, NaN held, stale ignored;
    a /clock jump back (use_sim_time) is counted and flagged."""
    from rclpy.experimental import EventsExecutor
    from rosgraph_msgs.msg import Clock

    from adl_slew.nodes.adl_controller import AdlControllerNode

    node = make(AdlControllerNode, context, mode='realtime', controller_name='bang_bang',
                max_age_s=0.5, use_sim_time=True)
    clock_node = rclpy.create_node('fake_clock', context=context)
    clock_pub = clock_node.create_publisher(Clock, '/clock', ros_qos.CLOCK)
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    executor.add_node(clock_node)
    plans = []
    node._plan_pub.publish = plans.append

    def spin_until(cond, what, timeout_s=20.0):
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, what
            executor.spin_once(timeout_sec=0.05)

    def clock(ns):
        clock_pub.publish(Clock(clock=conversions.to_time(ns)))

    try:
        ms = 1_000_000
        base = 10_000 * ms
        spin_until(lambda: clock_pub.get_subscription_count() > 0, 'clock matched')
        clock(base)
        spin_until(lambda: node.get_clock().now().nanoseconds == base, 'sim time')
        node._arm_client = FakeDriver('realtime', node.cfg.plant.max_torque_n_m)
        node._on_start(None, type('R', (), {})())
        assert node.state == 'starting'  # armed; waiting for a fresh measurement
        node._on_measurement(contract.joint_state_values_cdr(base, 0.0, 0.0, 0.001, 0.0))
        assert node.state == 'running'  # the plan starts lead + 2 samples after this one
        origin = base + (node.run.lead + 2) * ms
        meas = [contract.joint_state_values_cdr(origin + k * ms, 0.0, 0.0, 0.001, 0.15)
                for k in range(6)]
        for k in (0, 2):  # sample 1 is lost
            node._on_measurement(meas[k])
        node._on_measurement(contract.joint_state_values_cdr(origin + 3 * ms, 0.0, 0.0,
                                                             math.nan, 0.15))
        run = node.run
        assert run.k_observed == 4 and run.filled == 1  # samples 0..3, 1 filled
        assert run.guard.counts['non_finite'] == 1
        # A stale sample (1 s old against the clock) is ignored.
        clock(base + 1000 * ms)
        spin_until(lambda: node.get_clock().now().nanoseconds == base + 1000 * ms, 'sim time')
        node._on_measurement(meas[4])
        assert run.tracker.counts['stale'] == 1 and run.k_observed == 4
        # The clock jumps back: counted, flagged.
        clock(base)
        spin_until(lambda: run.inputs()['time_jumps_backward'] == 1, 'jump counted')
        flags = run.status().flags
        for flag in ('measurements_missing', 'measurements_rejected', 'measurements_stale',
                     'time_jump_backward'):
            assert flag in flags
        # The complete plan went out at the start (bang-bang is open loop: one plan).
        assert len(plans) == 1
        stamp, _, names, points = contract.read_plan_cdr(plans[0])
        assert stamp == origin and names == [contract.HUB_JOINT]
        assert [e for _, (e,) in points][-1] == 0.0 and 0.14 < points[0][1][0] <= 0.15
    finally:
        executor.remove_node(node)
        executor.remove_node(clock_node)
        node.destroy_node()
        clock_node.destroy_node()
        executor.shutdown()


def test_a_long_gap_restarts_the_sensors_and_gives_the_estimate_up(context):
    """A gap longer than max_gap_s is never filled: sensor_publisher restarts its rate
    differentiator after it; etfe_estimator publishes each window it can no longer estimate
    as a failure (ERROR, so the controller need not wait) and fills nothing."""
    from diagnostic_msgs.msg import DiagnosticStatus

    from adl_slew.nodes.etfe_estimator import EtfeEstimator
    from adl_slew.nodes.sensor_publisher import SensorPublisher

    ms = 1_000_000
    base = time.time_ns() // ms * ms
    sensors = make(SensorPublisher, context)
    sent = []
    sensors._pub.publish = sent.append
    try:
        for k in range(30):  # the hub turning at 100 counts per sample
            sensors._on_raw(contract.daq_raw_cdr(base + k * ms, 100 * k, 0.0, 0.0))
        sensors._on_raw(contract.daq_raw_cdr(base + 200 * ms, 20000, 0.0, 0.0))  # held
        sensors._on_raw(contract.daq_raw_cdr(base + 201 * ms, 20100, 0.0, 0.0))  # restart
        rates = [conversions.read_joint_state_values_cdr(m)[2] for m in sent]
        assert len(rates) == 31 and rates[29] > 1.0
        assert rates[30] == 0.0  # a new history: padded with its first sample
        st = sensors.node_status
        assert (st['input jumps'], st['input long_gaps'], st['input gaps']) == (1, 1, 0)
    finally:
        sensors.destroy_node()

    node = make(EtfeEstimator, context)
    out = []
    node._estimate_pub.publish = out.append
    try:
        trigger = CFG.controller.trigger_fraction * CFG.controller.allowable_root_moment_n_m
        k = 0
        while node.schedule is None or node.schedule.k_star is None:
            node._on_measurement(contract.joint_state_values_cdr(
                base + k * ms, 0.0, 0.0, trigger * k / 40, 0.15))
            k += 1
        windows = len(node.schedule.due) + node.schedule.runs
        assert windows >= 2
        for gap in (300, 301):
            node._on_measurement(contract.joint_state_values_cdr(
                base + (k + gap) * ms, 0.0, 0.0, 0.0, 0.15))
        levels = [(m.status[0].level, conversions.diagnostic_values(m)['window']) for m in out]
        assert len(levels) == windows
        assert all(level == DiagnosticStatus.ERROR for level, _ in levels[1:]), levels
        assert 'not estimated' in out[-1].status[0].message
        st = node.node_status
        assert st['maneuvers_given_up'] == 1 and 'filled' not in st
        assert node.start_ns is None and node.moment == []
    finally:
        node.destroy_node()
