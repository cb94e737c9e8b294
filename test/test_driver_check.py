"""``adl-slew driver-check``: plant_sim passes every check, in lockstep and in real time, and
a driver with one deliberate defect fails exactly the check for that defect."""
import pytest

rclpy = pytest.importorskip('rclpy')

from test_nodes_behaviour import Graph  # noqa: E402

from adl_slew.graph.driver_check import CHECKS, DriverChecker  # noqa: E402
from adl_slew.nodes.plant_sim import PlantSim  # noqa: E402


class OffGrid(PlantSim):
    """Stamps every 97th sample 0.3 periods late."""

    def _stamp(self, k):
        return super()._stamp(k) + (300_000 if k % 97 == 0 else 0)


class ArmsTwice(PlantSim):
    """Arms again while armed (its gate forgets it is armed)."""

    def _on_arm(self, request, response):
        self.gate.state = 'idle'
        return super()._on_arm(request, response)


class TakesForeignPlans(PlantSim):
    """Does not check the arming id."""

    def _on_plan(self, data):
        check = self.gate.check
        self.gate.check = lambda arming_id, origin, first: check(self.gate.arming_id, origin,
                                                                 first)
        try:
            super()._on_plan(data)
        finally:
            self.gate.check = check


class NoTorqueLimit(PlantSim):
    """Takes plans above its torque limit."""

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.plans.max_torque_n_m = float('inf')


class OneSampleLate(PlantSim):
    """Executes every plan one sample later than planned."""

    def _on_plan(self, data):
        from adl_slew import contract
        from adl_slew.nodes import conversions
        stamp, frame, names, points = conversions.read_plan_cdr(data)
        late = [(t + 1_000_000, effort) for t, effort in points]
        plan = contract.plan_from_message((stamp, frame, names, late), stamp, self.rate_hz)
        super()._on_plan(contract.plan_cdr(stamp, plan, self.rate_hz, frame))


class KeepsTheArming(PlantSim):
    """Goes on taking the arming's plans after its plan ran out."""

    def _check_execution(self, sample):
        end = self._plan_end
        self._plan_end = None
        super()._check_execution(sample)
        self._plan_end = end


class IgnoresStop(PlantSim):
    """Answers driver/stop but keeps the torque on."""

    def _on_stop(self, request, response):
        response.success = True
        response.message = 'ignored'
        return response


class ClockAfterFirstArm(PlantSim):
    """A real-time driver whose clock starts only after its first arming: that first reply
    has no stamp for the next sample (``next_sample_stamp_ns`` null), as a driver armed
    before its first tick."""

    armed_once = False

    def _tick(self):
        if self.armed_once:
            super()._tick()

    def _on_arm(self, request, response):
        response = super()._on_arm(request, response)
        self.first_reply = self.first_reply if self.armed_once else response.message
        self.armed_once = True
        return response


DEFECTS = [(OffGrid, 'sample_clock'), (ArmsTwice, 'arm_refused_while_armed'),
           (TakesForeignPlans, 'foreign_plan_refused'), (NoTorqueLimit, 'bad_plan_refused'),
           (OneSampleLate, 'plan_executed'), (KeepsTheArming, 'plan_after_end_refused'),
           (IgnoresStop, 'stop')]


def _check(context, cls, mode):
    """The checks on a driver of class ``cls`` in a namespace of its own (the drivers of
    earlier tests are not seen, whatever DDS still remembers of them)."""
    from rclpy.parameter import Parameter

    from test_nodes_behaviour import CFG
    graph = Graph(context)
    namespace = f'/check_{cls.__name__.lower()}_{mode}'
    try:
        values = {f'{g}.{k}': v for g, d in CFG.to_dict().items() if g in cls.groups
                  for k, v in d.items()}
        values.update(mode=mode, seed=1)
        driver = cls(context=context, namespace=namespace, parameter_overrides=[
            Parameter(name, value=value) for name, value in values.items()])
        graph.nodes.append(driver)
        graph.executor.add_node(driver)
        node = rclpy.create_node('driver_check', namespace=namespace, context=context)
        graph.nodes.append(node)
        graph.executor.add_node(node)
        checker = DriverChecker(node, lambda s: graph.executor.spin_once(timeout_sec=s), 1000.0)
        return {r.name: r for r in checker.run()}
    finally:
        graph.close()


@pytest.mark.parametrize('mode', ['lockstep', 'realtime'])
def test_plant_sim_passes_every_check(context, mode):
    results = _check(context, PlantSim, mode)
    assert list(results) == list(CHECKS)
    failed = {name: r.detail for name, r in results.items() if not r.passed}
    assert not failed
    print({name: r.detail for name, r in results.items()})


def test_a_driver_armed_before_its_clock_runs_is_armed_again_once_it_does(context):
    drivers = []

    class Recorded(ClockAfterFirstArm):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            drivers.append(self)

    results = _check(context, Recorded, 'realtime')
    assert '"next_sample_stamp_ns": null' in drivers[0].first_reply
    failed = {name: r.detail for name, r in results.items() if not r.passed}
    assert list(results) == list(CHECKS) and not failed


@pytest.mark.parametrize('cls, check', DEFECTS, ids=[c for _, c in DEFECTS])
def test_a_driver_with_one_defect_fails_exactly_that_check(context, cls, check):
    results = _check(context, cls, 'lockstep')
    failed = sorted(name for name, r in results.items() if not r.passed)
    assert failed == [check], {name: results[name].detail for name in failed}
