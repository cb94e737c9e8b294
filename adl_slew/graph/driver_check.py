"""``adl-slew driver-check``: exercise a running driver against the written contract.

What no anchor gives a lab: before a new hardware driver (or a changed ``plant_sim``) takes
part in a maneuver, this runs it through the contract of ``docs/topic_contract.md`` with small
torques (1 % of the driver's torque limit, for 60 samples at most) and prints each check
passed or failed by name:

``sample_clock``
    ``daq/raw`` stamps are on the sample grid, one period apart, none repeated or older.
``arm``
    ``driver/arm`` answers with the reply's keys (``arming_id``, ``mode``, ``next_sample``,
    ``next_sample_stamp_ns``, ``encoder_counts``, ``limits``) and ``driver/state`` says
    ``armed`` with that id.
``arm_refused_while_armed``
    A second ``driver/arm`` is refused.
``foreign_plan_refused``
    A plan with another arming id is refused (``driver/plan_events``) and never applied.
``bad_plan_refused``
    A plan above the driver's torque limit is refused whole and never applied.
``plan_executed``
    A plan of the arming is applied at its planned samples: the applied torque that
    ``daq/raw`` reports switches exactly at the plan's points.
``plan_after_end_refused``
    After the plan ran out (``driver/state`` idle, ``completed``), a plan with the same id is
    refused.
``stop``
    While a plan runs, ``driver/stop`` zeroes the applied torque within ``STOP_SAMPLES``
    samples and ends the arming (``stopped``).

Lockstep drivers (``mode`` in the arm reply) are driven through ``torque_plan/final_until``.
Exit status 0 when every check passed, 1 when one failed, 2 on bad input.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass

from adl_slew import contract

#: Torque of the test plans, as a fraction of the driver's torque limit [-].
TORQUE_FRACTION = 0.01
#: The applied torque must be zero at most this many samples after a stop's reply [samples].
STOP_SAMPLES = 20
#: Samples whose stamps the clock check looks at [samples].
CLOCK_SAMPLES = 300
#: Longest wait for any one step [s] (wall clock).
STEP_TIMEOUT_S = 10.0
CHECKS = ('sample_clock', 'arm', 'arm_refused_while_armed', 'foreign_plan_refused',
          'bad_plan_refused', 'plan_executed', 'plan_after_end_refused', 'stop')


@dataclass(frozen=True)
class CheckResult:
    """One check: its name, whether it passed and what was seen."""

    name: str
    passed: bool
    detail: str


class _Failed(Exception):
    pass


class DriverChecker:
    """The checks, on a node of the caller's and a function that spins it.

    Parameters
    ----------
    node : rclpy.node.Node
        Where the checker's endpoints live (in the driver's namespace).
    spin : callable
        ``spin(seconds)`` runs the executor the node (and, in tests, the driver) is in.
    sample_rate_hz : float
        The driver's sample rate [Hz].
    """

    def __init__(self, node, spin, sample_rate_hz: float):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import JointState
        from std_srvs.srv import Trigger

        from adl_slew.nodes import conversions, ros_qos

        self.node, self.spin, self.rate_hz = node, spin, float(sample_rate_hz)
        self.conversions, self.Trigger = conversions, Trigger
        self.raw: list = []          # (stamp, applied torque)
        self.events: list = []       # plan event values
        self.states: list = []       # driver/state values
        node.create_subscription(JointState, contract.DAQ_RAW.name, self._on_raw,
                                 ros_qos.profile(contract.DAQ_RAW), raw=True)
        node.create_subscription(DiagnosticArray, contract.PLAN_EVENTS.name,
                                 lambda m: self.events.append(conversions.diagnostic_values(m)),
                                 ros_qos.profile(contract.PLAN_EVENTS))
        node.create_subscription(DiagnosticArray, contract.DRIVER_STATE.name,
                                 lambda m: self.states.append(conversions.diagnostic_values(m)),
                                 ros_qos.profile(contract.DRIVER_STATE))
        self.plans = node.create_publisher(ros_qos.msg_type(contract.TORQUE_PLAN),
                                           contract.TORQUE_PLAN.name,
                                           ros_qos.profile(contract.TORQUE_PLAN))
        self.final = node.create_publisher(ros_qos.msg_type(contract.FINAL_UNTIL),
                                           contract.FINAL_UNTIL.name, ros_qos.STREAM)
        self.arm_client = node.create_client(Trigger, contract.ARM_SERVICE)
        self.stop_client = node.create_client(Trigger, contract.STOP_SERVICE)
        self.lockstep = False
        self.origin_ns = 0

    # ------------------------------------------------------------------ plumbing
    def _on_raw(self, data: bytes) -> None:
        try:
            stamp, _, _, torque = self.conversions.read_daq_raw_cdr(data)
        except ValueError:
            return
        self.raw.append((stamp, torque))

    def _until(self, condition, what: str, timeout_s: float = STEP_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise _Failed(f'timed out waiting for {what}')
            self.spin(0.02)

    def _call(self, client):
        self._until(client.service_is_ready, f'{client.srv_name} to be offered')
        future = client.call_async(self.Trigger.Request())
        self._until(future.done, f'{client.srv_name} to answer')
        return future.result()

    def _sample(self, stamp_ns: int) -> int:
        return contract.sample_index(stamp_ns, self.origin_ns, self.rate_hz)

    def _stamp(self, k: int) -> int:
        return contract.sample_time_ns(self.origin_ns, k, self.rate_hz)

    def _publish(self, plan, arming_id: str) -> int:
        """Publish a plan (samples from the checker's origin); the plan events before it."""
        before = len(self.events)
        self.plans.publish(contract.plan_cdr(self.origin_ns, plan, self.rate_hz, arming_id))
        self._until(lambda: len(self.events) > before, 'the plan event of a plan')
        return before

    def _run_to(self, k: int) -> None:
        """Until ``daq/raw`` has reached sample k (lockstep: let the driver run there)."""
        if self.lockstep:
            self.final.publish(self.conversions.to_time(self._stamp(k + 1)))
        self._until(lambda: self.raw and self._sample(self.raw[-1][0]) >= k,
                    f'daq/raw to reach sample {k}')

    def _applied(self, k0: int, k1: int) -> dict:
        return {self._sample(s): t for s, t in self.raw if k0 <= self._sample(s) < k1}

    def _arm(self) -> dict:
        reply = self._call(self.arm_client)
        if not reply.success:
            raise _Failed(f'driver/arm refused: {reply.message}')
        try:
            armed = json.loads(reply.message)
        except ValueError:
            raise _Failed(f'driver/arm reply is not JSON: {reply.message[:200]!r}') from None
        missing = [key for key in ('arming_id', 'mode', 'next_sample', 'next_sample_stamp_ns',
                                   'encoder_counts', 'limits') if key not in armed]
        if missing:
            raise _Failed(f'driver/arm reply lacks {missing}')
        self.lockstep = armed['mode'] == 'lockstep'
        return armed

    # ------------------------------------------------------------------ checks
    def run(self) -> list:
        """Every check in order, each on an arming of its own (the driver stopped before it),
        so that one defect fails one check."""
        results = []
        self._call(self.stop_client)
        for name in CHECKS:
            self._armed = None
            try:
                detail = getattr(self, '_check_' + name)()
                results.append(CheckResult(name, True, detail or 'ok'))
            except _Failed as exc:
                results.append(CheckResult(name, False, str(exc)))
            finally:
                self._release()
        return results

    def _release(self) -> None:
        """End the check's arming: a plan of zero torque, which ends at once (not relying on
        driver/stop, which one check tests), else driver/stop."""
        from adl_slew.core.plan import TorquePlan
        armed, self._armed = self._armed, None
        if armed is None:
            return
        try:
            k = self._first(armed)
            self._publish(TorquePlan((k,), (0.0,)), armed['arming_id'])
            self._run_to(k + 2)
            self._until(lambda: self.states and self.states[-1].get('state') == 'idle',
                        'the driver idle', timeout_s=1.0)
        except _Failed:
            try:
                self._call(self.stop_client)
            except _Failed:
                pass

    def _fresh(self) -> dict:
        """Arm the driver for one check; the arm reply.

        A real-time driver armed before its clock runs (before its first sample) has no
        stamp for the next sample yet (``next_sample_stamp_ns`` null): it is stopped, its
        first sample awaited and armed again; a stamp still missing fails the check.
        """
        armed = self._arm()
        if armed['next_sample_stamp_ns'] is None and not self.lockstep:
            self._call(self.stop_client)
            self._until(lambda: self.raw, "the driver's first sample")
            armed = self._arm()
        if armed['next_sample_stamp_ns'] is None:
            raise _Failed('driver/arm reply gives no next_sample_stamp_ns (null) '
                          + ('in lockstep' if self.lockstep else 'after its first sample'))
        self._armed = armed
        self.origin_ns = int(armed['next_sample_stamp_ns']) - round(
            int(armed['next_sample']) * contract.NS_PER_S / self.rate_hz)
        self.level = TORQUE_FRACTION * float(armed['limits']['max_torque_n_m'])
        return armed

    def _first(self, armed: dict) -> int:
        """A first sample safely ahead of the driver's clock."""
        now = self._sample(self.raw[-1][0]) + 1 if self.raw else int(armed['next_sample'])
        return max(now, int(armed['next_sample'])) + (0 if self.lockstep else 200)

    def _grid(self, samples) -> str:
        period = contract.NS_PER_S / self.rate_hz
        for (a, _), (b, _) in zip(samples, samples[1:]):
            steps = (b - a) / period
            if abs(steps - round(steps)) > 1e-3 or round(steps) < 1:
                raise _Failed(f'daq/raw stamps {a} -> {b} ns: {steps:.4f} sample periods '
                              'apart (a whole number >= 1 expected)')
        return f'{len(samples)} stamps on the {self.rate_hz:g} Hz grid'

    def _check_sample_clock(self) -> str:
        armed = self._fresh()
        if not self.lockstep:
            seen = len(self.raw)
            self._until(lambda: len(self.raw) >= seen + CLOCK_SAMPLES,
                        f'{CLOCK_SAMPLES} daq/raw samples')
            return self._grid(self.raw[seen:])
        # A lockstep driver publishes only as far as the plan is final: let it run.
        k = self._first(armed)
        seen = len(self.raw)
        self._run_to(k + CLOCK_SAMPLES)
        return self._grid(self.raw[seen:])

    def _check_arm(self) -> str:
        armed = self._fresh()
        self._until(lambda: any(s.get('state') == 'armed'
                                and s.get('arming_id') == armed['arming_id']
                                for s in self.states), 'driver/state armed with the id')
        return f'armed {armed["arming_id"]} ({armed["mode"]}) from sample {armed["next_sample"]}'

    def _check_arm_refused_while_armed(self) -> str:
        self._fresh()
        reply = self._call(self.arm_client)
        if reply.success:
            raise _Failed('a second driver/arm was accepted while armed')
        return f'refused: {reply.message}'

    def _refused(self, plan, arming: str, what: str, armed: dict) -> str:
        before = self._publish(plan, arming)
        event = self.events[before]
        if not event.get('refused'):
            raise _Failed(f'{what} plan accepted: {event}')
        end = plan.samples[-1] + 5
        self._run_to(end)
        moved = sorted(j for j, t in self._applied(plan.first, end).items() if t != 0.0)
        if moved:
            raise _Failed(f'{what} plan applied at samples {moved[:5]}')
        return f'refused: {event["refused"]}'

    def _check_foreign_plan_refused(self) -> str:
        from adl_slew.core.plan import TorquePlan
        armed = self._fresh()
        k = self._first(armed)
        other = 'f' * 16 if armed['arming_id'] != 'f' * 16 else 'e' * 16
        return self._refused(TorquePlan((k, k + 20), (self.level, 0.0)), other, 'foreign',
                             armed)

    def _check_bad_plan_refused(self) -> str:
        from adl_slew.core.plan import TorquePlan
        armed = self._fresh()
        k = self._first(armed)
        over = 2.0 * float(armed['limits']['max_torque_n_m'])
        return self._refused(TorquePlan((k, k + 20), (over, 0.0)), armed['arming_id'],
                             'over-limit', armed)

    def _run_plan(self, armed: dict) -> tuple:
        """A three-point plan of the arming, run to past its end: (first sample, event)."""
        from adl_slew.core.plan import TorquePlan
        k = self._first(armed)
        plan = TorquePlan((k, k + 20, k + 40), (self.level, -self.level, 0.0))
        event = self.events[self._publish(plan, armed['arming_id'])]
        if event.get('refused'):
            raise _Failed(f'the arming\'s plan was refused: {event["refused"]}')
        self._run_to(k + 60)
        return k, event

    def _check_plan_executed(self) -> str:
        k, event = self._run_plan(self._fresh())
        applied = self._applied(k - 5, k + 60)
        planned = {j: (0.0 if j < k or j >= k + 40 else self.level if j < k + 20
                       else -self.level) for j in range(k - 5, k + 60)}
        wrong = sorted(j for j in applied if applied[j] != planned[j])
        if wrong or len(applied) < 65:
            raise _Failed(f'applied torque off the plan at samples {wrong[:5]} (planned '
                          f'switches at {k}, {k + 20}, {k + 40}; {len(applied)} of 65 '
                          f'samples seen; late: {event.get("late_samples")})')
        return f'switches at {k}, {k + 20}, {k + 40} as planned'

    def _check_plan_after_end_refused(self) -> str:
        from adl_slew.core.plan import TorquePlan
        armed = self._fresh()
        self._run_plan(armed)
        self._until(lambda: self.states and self.states[-1].get('state') == 'idle',
                    'driver/state idle after the plan ran out')
        if self.states[-1].get('ended') != 'completed':
            raise _Failed(f'driver/state: the arming ended {self.states[-1].get("ended")}')
        k = self._first(armed)
        event = self.events[self._publish(TorquePlan((k, k + 20), (self.level, 0.0)),
                                          armed['arming_id'])]
        if not event.get('refused'):
            raise _Failed('a plan of the ended arming was accepted')
        return f'refused: {event["refused"]}'

    def _check_stop(self) -> str:
        from adl_slew.core.plan import TorquePlan
        armed = self._fresh()
        k = self._first(armed)
        # Alternating, so the hub stays near where it is; long enough to be stopped inside.
        level = self.level
        plan = TorquePlan((k, k + 30, k + 60, k + 90, k + 120),
                          (level, -level, level, -level, 0.0))
        self._publish(plan, armed['arming_id'])
        self._run_to(k + 10)
        reply = self._call(self.stop_client)
        if not reply.success:
            raise _Failed(f'driver/stop refused: {reply.message}')
        at = self._sample(self.raw[-1][0])
        self._run_to(at + STOP_SAMPLES + 5)
        late = [j for j, t in self._applied(at + STOP_SAMPLES, at + STOP_SAMPLES + 5).items()
                if t != 0.0]
        if late:
            raise _Failed(f'torque still applied {STOP_SAMPLES} samples after the stop')
        self._until(lambda: self.states and self.states[-1].get('state') == 'idle',
                    'driver/state idle after the stop')
        if self.states[-1].get('ended') != 'stopped':
            raise _Failed(f'driver/state: the arming ended {self.states[-1].get("ended")}')
        return f'torque zero within {STOP_SAMPLES} samples of the reply, arming stopped'


def print_results(results, out=sys.stdout) -> None:
    """One line per check, then the count."""
    for r in results:
        print(f'{"PASS" if r.passed else "FAIL"}  {r.name}: {r.detail}', file=out)
    failed = sum(not r.passed for r in results)
    print(f'{len(results) - failed} of {len(results)} checks passed', file=out)


def main(argv=None) -> int:
    """``adl-slew driver-check [--namespace NS] [--sample-rate-hz R]``."""
    parser = argparse.ArgumentParser(prog='adl-slew driver-check', description=__doc__.split(
        '\n\n')[0])
    parser.add_argument('--namespace', default='/', help='the driver\'s namespace')
    parser.add_argument('--sample-rate-hz', type=float, default=1000.0,
                        help='the driver\'s sample rate [Hz]')
    args = parser.parse_args(argv)
    if not (math.isfinite(args.sample_rate_hz) and args.sample_rate_hz > 0.0):
        print(f'adl-slew driver-check: --sample-rate-hz = {args.sample_rate_hz!r} is not '
              'allowed; allowed range (0, inf)', file=sys.stderr)
        return 2
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    context = rclpy.Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(f'driver_check_{os.getpid()}', namespace=args.namespace,
                             context=context)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    try:
        checker = DriverChecker(node, lambda s: executor.spin_once(timeout_sec=s),
                                args.sample_rate_hz)
        results = checker.run()
    finally:
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    print_results(results)
    return 0 if all(r.passed for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
