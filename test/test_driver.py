"""The simulated driver's tape (core.driver): blocks ahead under the plan, cut by revisions."""
import numpy as np
import pytest

from adl_slew import contract
from adl_slew.core.driver import PlanTape
from adl_slew.core.params import load_config
from adl_slew.core.plan import PlanExecutor, TorquePlan
from adl_slew.core.plant import Plant
from adl_slew.core.sensors import Daq, SensorProcessor

CFG = load_config('config/table1.yaml')
DT = CFG.maneuver.dt_s
LIMIT = CFG.plant.max_torque_n_m


def stepped(plan_at, n, seed=3):
    """The reference: one sample at a time, the plan read at each sample."""
    plant, daq = Plant(CFG.plant, DT), Daq(CFG.sensors, seed)
    rows = []
    for k in range(n):
        torque = plant.saturate(plan_at(k))
        out = plant.outputs(plant.state)
        raw = daq.sample(np.array([out.root_moment_n_m]), np.array([out.hub_angle_rad]))
        rows.append((torque, float(out.hub_angle_rad), float(out.hub_rate_rad_s),
                     float(out.root_moment_n_m), int(raw.encoder_counts[0]),
                     float(raw.gauge_v[0])))
        plant.advance(torque, 1)
    return np.array(rows)


def taped(executor, n, seed=3, block=50, revisions=(), prefetch=False):
    """The tape, with revisions (arrival sample, plan) applied as a driver would (and with
    ``prefetch``, the next block computed after every read, as the real-time driver does
    after each packet)."""
    tape = PlanTape(Plant(CFG.plant, DT), Daq(CFG.sensors, seed), executor, block)
    pending = dict(revisions)
    rows = []
    while tape.k < n:
        if tape.k in pending:
            plan = pending.pop(tape.k)
            late, reason = executor.revise(plan, tape.k)
            assert reason is None
            tape.revised(plan.first)
        s = tape.next()
        rows.append((s.torque_n_m, s.hub_angle_rad, s.hub_rate_rad_s, s.root_moment_n_m,
                     s.encoder_counts, s.gauge_v))
        if prefetch:
            tape.prefetch()
    return np.array(rows)


def bang():
    return TorquePlan([10, 300, 600], [0.02, -0.02, 0.0])


def test_the_tape_equals_stepping_sample_by_sample():
    plan = bang()
    executor = PlanExecutor(LIMIT)
    executor.revise(plan, 0)
    ref = stepped(lambda k: 0.0 if k < 10 else plan.value_at(k), 800)
    for block in (1, 7, 50, 1000):
        got = taped(PlanExecutor(LIMIT), 800, block=block,
                    revisions=[(0, plan)])
        # Torque, encoder counts and gauge voltage exactly; the state to rounding.
        np.testing.assert_array_equal(got[:, [0, 4, 5]], ref[:, [0, 4, 5]])
        np.testing.assert_allclose(got[:, 1:4], ref[:, 1:4], rtol=0, atol=1e-12)
    assert np.abs(ref[:, 1]).max() > 0.01  # the hub moved: the test compares a slew


def test_a_revision_cuts_the_tape_where_it_changes_the_plan():
    first = bang()
    # Arrives at sample 250 (the tape has computed up to 300 ahead), changes from 280 on.
    revision = TorquePlan([280, 450, 700], [-0.01, 0.015, 0.0])
    final = PlanExecutor(LIMIT)
    final.revise(first, 0)
    final.revise(revision, 250)
    ref = stepped(lambda k: final.torque_at(k), 900)
    for prefetch in (False, True):
        got = taped(PlanExecutor(LIMIT), 900, block=50, revisions=[(0, first), (250, revision)],
                    prefetch=prefetch)
        np.testing.assert_array_equal(got[:, [0, 4, 5]], ref[:, [0, 4, 5]])
        np.testing.assert_allclose(got[:, 1:4], ref[:, 1:4], rtol=0, atol=1e-12)
        assert got[280, 0] == -0.01 and got[279, 0] == 0.02


def test_a_late_revision_applies_from_the_next_sample():
    first = bang()
    revision = TorquePlan([200, 500], [-0.01, 0.0])  # arrives at 230: 30 samples late
    executor = PlanExecutor(LIMIT)
    got = taped(executor, 600, revisions=[(0, first), (230, revision)])
    assert got[229, 0] == 0.02 and got[230, 0] == -0.01
    assert executor.counts['late'] == 1 and executor.counts['late_samples'] == 30


def test_block_size_is_checked_by_name():
    with pytest.raises(ValueError, match='block_samples = 0'):
        PlanTape(Plant(CFG.plant, DT), Daq(CFG.sensors, 0), PlanExecutor(LIMIT), 0)


def test_the_sensor_node_path_equals_the_block_calibration():
    rng = np.random.default_rng(1)
    codes = rng.integers(0, 2 ** CFG.sensors.adc_bits, 500)
    counts = np.cumsum(rng.integers(-3, 40, 500))
    block = SensorProcessor(CFG.sensors, DT).process(codes, counts)
    one = SensorProcessor(CFG.sensors, DT)
    rows = np.array([one.process_one(int(c), int(n)) for c, n in zip(codes, counts)])
    for i, name in enumerate(('gauge_v', 'root_moment_n_m', 'hub_angle_rad', 'hub_rate_rad_s')):
        np.testing.assert_array_equal(rows[:, i], getattr(block, name), err_msg=name)
    with pytest.raises(ValueError, match='adc_code'):
        one.process_one(-1, 0)
    with pytest.raises(ValueError, match='encoder_counts'):
        one.process_one(0, 1.5)


def test_the_fixed_layout_codec_is_the_general_one():
    for stamp in (0, 1, 1_734_000_000_123_456_789):
        fast = contract.daq_raw_cdr(stamp, -12345, 0.5123, -0.02)
        assert fast == contract.joint_state_cdr(stamp, contract.DAQ_NAMES,
                                                (-12345.0, 0.5123, -0.02))
        assert contract.read_daq_raw_cdr(fast) == (stamp, -12345, 0.5123, -0.02)
        values = contract.joint_state_values_cdr(stamp, 1.0, 2.0, 3.0, 4.0)
        assert contract.read_joint_state_values_cdr(values) == (stamp, 1.0, 2.0, 3.0, 4.0)
    # Another layout (names in another order, a frame id) is read by the general path.
    other = contract.joint_state_cdr(7, [contract.GAUGE_CHANNEL, contract.ENCODER_CHANNEL],
                                     (0.25, 3.0), frame_id='daq')
    assert contract.DAQ_LAYOUT.decode(other) is None
    assert contract.read_daq_raw_cdr(other)[:3] == (7, 3, 0.25)
    with pytest.raises(ValueError, match='not an integer count'):
        contract.read_daq_raw_cdr(contract.DAQ_LAYOUT.encode(7, (0.5, 0.1, 0.0)))


# ----------------------------------------------------------------------------- arming
def _gate(timeout_s=1.0):
    from adl_slew.core.driver import ArmingGate
    ids = iter(['aaaa', 'aaaa', 'bbbb', 'cccc'])
    return ArmingGate(timeout_s, token=lambda: next(ids))


def test_the_gate_takes_only_the_armed_controllers_plans_while_the_arming_lasts():
    gate = _gate()
    assert 'not armed' in gate.check('', 0, 0)
    first = gate.arm(10, now_s=0.0)
    assert first == 'aaaa' and gate.state == 'armed'
    with pytest.raises(RuntimeError, match='armed'):
        gate.arm(11, now_s=0.1)
    assert 'not the armed one' in gate.check('zzzz', 0, 20)
    assert 'before the arming' in gate.check(first, 0, 9)
    assert gate.check(first, 5_000_000, 15) is None
    gate.accepted(5_000_000)
    assert gate.state == 'executing'
    assert 'origin' in gate.check(first, 6_000_000, 15)
    assert gate.check(first, 5_000_000, 3) is None   # a revision of the same maneuver
    gate.end('completed')
    assert gate.state == 'idle' and 'completed' in gate.check(first, 5_000_000, 15)
    second = gate.arm(100, now_s=1.0)
    assert second == 'bbbb'                # never an id issued before ('aaaa' drawn again)
    assert 'not the armed one' in gate.check(first, 5_000_000, 120)
    gate.end('hard_limit')
    assert gate.counts == {'armings': 2, 'arm_refused': 1, 'completed': 1, 'stopped': 0,
                           'expired': 0, 'limit_trips': 1, 'not_armed': 2, 'foreign': 4}


def test_an_arming_without_a_plan_expires():
    gate = _gate(timeout_s=1.0)
    gate.arm(0, now_s=10.0)
    assert not gate.expire(10.9) and gate.state == 'armed'
    assert gate.expire(11.1) and gate.state == 'idle' and gate.ended == 'expired'
    gate.arm(0, now_s=20.0)
    gate.accepted(0)
    assert not gate.expire(100.0)          # executing: the plan is complete, it runs out


def test_driver_limits_name_what_a_state_breaks_and_refuse_bad_values():
    from adl_slew.core.driver import DriverLimits
    limits = DriverLimits(0.15, -1.0, 2.0, 1.5, 0.02)
    assert limits.violation(0.5, 1.0) is None
    assert 'envelope' in limits.violation(2.5, 0.0)
    assert 'envelope' in limits.violation(float('nan'), 0.0)
    assert 'hub rate' in limits.violation(0.0, -1.6)
    assert 'hub rate' in limits.violation(0.0, float('nan'))
    with pytest.raises(ValueError, match='hub_rate_max_rad_s'):
        DriverLimits(0.15, -1.0, 2.0, 0.0, 0.02)
    with pytest.raises(ValueError, match='hub_angle_min_rad'):
        DriverLimits(0.15, 2.0, 1.0, 1.5, 0.02)


def test_settling_puts_the_beam_at_rest_on_an_encoder_count():

    plant = Plant(CFG.plant, CFG.maneuver.dt_s)
    daq = Daq(CFG.sensors, 3)
    plans = PlanExecutor(CFG.plant.max_torque_n_m)
    plans.revise(TorquePlan((0, 300), (0.1, 0.0)), 0)
    tape = PlanTape(plant, daq, plans)
    for _ in range(400):
        tape.next()
    moving = tape.peek()
    tape.settle(Daq(CFG.sensors, 3))
    rest = [tape.next() for _ in range(50)]
    assert {s.encoder_counts for s in rest} == {moving.encoder_counts}
    assert all(s.hub_rate_rad_s == 0.0 and s.root_moment_n_m == 0.0 for s in rest)
    # The noise restarts from the seed: the gauge reads what a fresh DAQ reads at rest.
    fresh = Daq(CFG.sensors, 3).sample(np.zeros(50), np.zeros(50))
    assert [s.gauge_v for s in rest] == fresh.gauge_v.tolist()


@pytest.mark.parametrize('block', [1, 7, 50, 1000])
@pytest.mark.parametrize('read_before', [0, 120, 150, 260])
def test_the_noise_restarts_at_the_given_sample_wherever_the_blocks_are(block, read_before):
    # The maneuver's sample 0 (150) gets the seed's first draw however far the tape has read
    # or computed ahead when told (a real-time driver told on the first plan's arrival);
    # what was read before keeps its noise; a revision before the restart (cutting a block
    # that ends there) still gives the first stream's noise before it. Told after it has
    # been read (260), the restart is at the next sample read.
    plan = bang()
    executor = PlanExecutor(LIMIT)
    executor.revise(plan, 0)
    ref = stepped(lambda k: 0.0 if k < 10 else plan.value_at(k), 500, seed=3)
    tape = PlanTape(Plant(CFG.plant, DT), Daq(CFG.sensors, 3), executor, block)
    rows = [tape.next() for _ in range(read_before)]
    tape.restart_noise(150, Daq(CFG.sensors, 5))
    if read_before < 140:
        executor.revise(TorquePlan([140, 300, 600], [0.02, -0.02, 0.0]), tape.k)
        tape.revised(140)
    rows += [tape.next() for _ in range(500 - read_before)]
    gauge = np.array([s.gauge_v for s in rows])
    first = max(150, read_before)
    np.testing.assert_array_equal(gauge[:first], ref[:first, 5])
    moment = np.array([s.root_moment_n_m for s in rows])
    angle = np.array([s.hub_angle_rad for s in rows])
    fresh = Daq(CFG.sensors, 5).sample(moment[first:], angle[first:])
    np.testing.assert_array_equal(gauge[first:], fresh.gauge_v)
    assert not np.array_equal(gauge[first:], ref[first:, 5])
    # The plant is not touched: the torque and the state are those of the plan.
    np.testing.assert_array_equal([s.torque_n_m for s in rows], ref[:, 0])
