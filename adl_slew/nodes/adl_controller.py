"""``adl_controller``: the command generators of the core (bang_bang, zv, zvd, ei, dl, adl).

A maneuver starts on ``~/start`` (``std_srvs/Trigger``). The node then runs the offline
loop of ``adl_slew.core.simulate`` one sample at a time: the command of sample k depends on
the measurements up to k - 1; each measurement is observed once its sample has been
commanded; estimates (``estimate``, for ``adl``) are applied before the command of sample
``n + L``, n being the estimator's window length and L = ``controller.estimate_latency_s``;
the maneuver ends ``maneuver.residual_window_s`` after the command has gone to zero for good
(or after ``MAX_MANEUVER_S``, flag ``timeout``), and the node stops commanding.

``mode``:

``lockstep`` (simulation only; needs ``use_sim_time``)
    The first command goes out at once, stamped with the current (simulation) time, and the
    command of sample ``n + L`` is held until the estimate of window n (or the estimator's
    failure) has arrived, for at most ``estimate_timeout_s`` of wall time: the run equals
    the offline simulation.
``realtime`` (hardware)
    The first command goes out on the next fresh measurement (at most ``START_MAX_LAG_S``
    old), for the sample after it; estimates are applied when they arrive and the command
    never waits.

The status (``controller/status``, latched) is published whenever it changes: state
(``idle``, ``running``, ``waiting_for_estimate``, ``done``), phase, switch times, DL, A3, the
omega_1 in use, t*, the estimates applied, flags, and the input counters (``inputs``).

Faults (defined behaviour; each flagged in the status and counted in ``inputs``):

- no estimate (estimator dead or silent): in real time the core commits with the model's
  omega_1 x ``controller.fallback_margin_ratio`` at the sample its own t2 falls on, so the
  fallback is never late (``fallback_model``); in lockstep the controller first waits
  ``estimate_timeout_s`` of wall time (``estimator_failed``), then the same;
- an estimate after t2 would have come: the core's ``estimate_late`` (t2 at once, A3 and t3
  recomputed) or, after the fallback, ``estimate_after_commit``;
- measurements: stale (older than ``max_age_s``), repeated or older ones (also after a jump
  back of the clock, ``time_jump_backward``) are ignored; non-finite values and moment
  spikes are replaced by the last accepted measurement (``measurements_rejected``); lost
  samples are filled by linear interpolation between their neighbours once the next one
  arrives (``measurements_missing``), so the loop never waits for a sample that will not
  come; a stamp spacing that is not a whole number of sample periods sets ``rate_mismatch``;
- a non-finite command (never produced by the core) would go out as zero
  (``command_non_finite``).
- ``controller.dl_ratio`` outside the feasible band of eq (18) for the model's frequency
  ratio and ``controller.trigger_fraction`` is refused at start and on set.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from adl_slew import contract
from adl_slew.core.controllers import ControllerStatus
from adl_slew.core.guards import LIMIT_FLAG, SampleGuard, StreamTracker, interpolate
from adl_slew.core.maneuver import ManeuverSession, check_adl_feasible
from adl_slew.core.controllers import CONTROLLERS
from adl_slew.core.plant import modal_model
from adl_slew.core.sensors import Measurement

from . import conversions
from .base import (INPUT_PARAMETERS, MODES, STEADY, TestbedNode, choice_parameter, main_for,
                   range_parameter, watch_time_jumps)

NAN_ARRAY = np.array([np.nan])
#: Real-time mode: the first command follows a measurement at most this old [s], waiting
#: for one at most START_TIMEOUT_S [s].
START_MAX_LAG_S = 0.005
START_TIMEOUT_S = 2.0


class AdlControllerNode(TestbedNode):
    """The command generator; see the module docstring."""

    node_name = contract.CONTROLLER
    groups = ('plant', 'maneuver', 'controller', 'estimator')
    own_parameters = (
        choice_parameter('controller_name', 'adl', 'Command generator of the next '
                         'maneuver', CONTROLLERS, read_only=False),
        choice_parameter('mode', 'realtime',
                         'lockstep: first command at once and wait for estimates '
                         '(simulation only, the run equals the offline one); realtime: '
                         'start on the next fresh measurement, never wait (hardware)', MODES),
        range_parameter('estimate_timeout_s', 30.0,
                        'Lockstep mode: longest wait for an estimate, in wall-clock time; '
                        'then the controller goes on without it (flag estimator_failed) '
                        '[s]', 0.0, 3600.0, low_open=True, read_only=False),
    ) + INPUT_PARAMETERS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.lockstep = self.own('mode') == 'lockstep'
        if self.lockstep and not self.get_parameter('use_sim_time').value:
            # The first command is stamped with this node's clock, which must be the plant's.
            raise ValueError("mode = 'lockstep' needs use_sim_time = true (the simulation "
                             'time plant_sim publishes on /clock)')
        modal_model(self.cfg.plant)  # computed once now rather than in the first ~/start
        self._cmd_pub = self.contract_publisher(contract.TORQUE_COMMAND, WrenchStamped)
        self._status_pub = self.contract_publisher(contract.STATUS, DiagnosticArray)
        self.contract_subscription(contract.MEASUREMENT, JointState, self._on_measurement,
                                   raw=True)
        self.contract_subscription(contract.ESTIMATE, DiagnosticArray, self._on_estimate)
        self.create_service(Trigger, '~/' + contract.START_SERVICE, self._on_start)
        self.create_timer(0.1, self._check_wait, clock=STEADY)
        self.state = 'idle'
        self.run = None
        self._last_status = None
        self.node_status = {'sample_rate_hz': self.cfg.maneuver.sample_rate_hz}
        self.jumps = {}
        self._jumps = watch_time_jumps(self, self.jumps)
        self._publish_status()

    def _validate(self, values: dict):
        """The core's checks and, for ``adl``, a non-empty feasible DL band (eq 18)."""
        cfg = super()._validate(values)
        if values.get('controller_name') == 'adl':
            check_adl_feasible(cfg)
        return cfg

    # ------------------------------------------------------------------ start
    def _on_start(self, request, response):
        if self.state in ('starting', 'running', 'waiting_for_estimate'):
            response.success = False
            response.message = f'a maneuver is already {self.state.replace("_", " ")}'
            return response
        self.run = _Run(self.cfg, self.own('controller_name'))
        self.run.jumps, self.run.jumps_at_start = self.jumps, self.jumps['time_jumps_backward']
        self.run.tracker = StreamTracker(self.run.rate_hz, self.own('max_age_s'))
        self.run.guard = SampleGuard([None, None, self.own('spike_limit_n_m')],
                                     self.own('spike_max_rejects'))
        if self.lockstep:
            self.run.start_ns = self.get_clock().now().nanoseconds
            self.state = 'running'
            self._advance()
        else:
            self.state = 'starting'
            self.run.wait_until = STEADY.now().nanoseconds + int(START_TIMEOUT_S * 1e9)
            self._publish_status()
        response.success = True
        response.message = (f'{self.run.name} maneuver started ({self.own("mode")}, '
                            f'{self.cfg.maneuver.slew_angle_deg:g} deg)')
        self.get_logger().info(response.message)
        return response

    # ------------------------------------------------------------------ inputs
    def _on_measurement(self, data: bytes) -> None:
        run = self.run
        if run is None or self.state not in ('starting', 'running', 'waiting_for_estimate'):
            return
        stamp, angle, rate, moment, _ = conversions.read_joint_state_values_cdr(data)
        missing = run.tracker.accept(stamp, self.get_clock().now().nanoseconds)
        if missing is None:
            self.get_logger().warning(f'measurement at t = {stamp / 1e9:.6f} s ignored '
                                      f'(stale, older or repeated: {run.tracker.counts})',
                                      throttle_duration_sec=1.0)
            self._publish_status()
            return
        (angle, rate, moment), reason = run.guard.check((angle, rate, moment), missing)
        if reason is not None:
            self.get_logger().warning(f'measurement at t = {stamp / 1e9:.6f} s rejected '
                                      f'({reason}); holding the last accepted one',
                                      throttle_duration_sec=1.0)
        if self.state == 'starting':
            # Start on a fresh sample: a backlog (this node late after start-up, say) would
            # put the first command a long way into the past.
            lag_ns = self.get_clock().now().nanoseconds - stamp
            if lag_ns > START_MAX_LAG_S * 1e9 and STEADY.now().nanoseconds < run.wait_until:
                return
            if lag_ns > START_MAX_LAG_S * 1e9:
                self.get_logger().warning(f'starting on a sample {lag_ns / 1e6:.0f} ms old: '
                                          'this graph does not keep up with the sample rate')
            run.start_ns = stamp + int(round(contract.NS_PER_S / run.rate_hz))
            self.state = 'running'
            self._advance()
            return
        k = contract.sample_index(stamp, run.start_ns, run.rate_hz)
        if k < run.k_observed or k in run.pending:
            return  # before the start, or repeated
        values = (angle, rate, moment)
        last_k, last = run.last_received
        first = max(run.k_observed, last_k + 1)
        if k > first and last is not None:
            # Samples lost: filled between the neighbours, so the loop does not wait for them.
            for j, filled in zip(range(last_k + 1, k), interpolate(last, values, k - last_k - 1)):
                if j >= run.k_observed and j not in run.pending:
                    run.pending[j] = _measurement(filled)
                    run.filled += 1
        run.last_received = (k, values)
        run.pending[k] = _measurement(values)
        self._advance()

    def _on_estimate(self, msg: DiagnosticArray) -> None:
        run = self.run
        if run is None or not run.is_adl or not msg.status:
            return
        values = conversions.diagnostic_values(msg)
        if values.get('maneuver_start_ns') != run.start_ns:
            return  # latched from an earlier maneuver, or before this one started
        n = values.get('n_samples')
        if msg.status[0].level == DiagnosticStatus.OK:
            estimate = contract.estimate_from_values(values)
        else:
            estimate = None
            self.get_logger().warning(f'estimator failed: {msg.status[0].message}')
        run.arrived[n] = estimate
        if self.timing is not None:
            # Benchmark timing: when each estimate arrived (real time: was applied), and
            # before which command; `adl-slew bench` compares it with the window's end (t*).
            self.timing.setdefault('estimates', []).append({
                'maneuver_start_ns': run.start_ns, 'n_samples': n,
                'arrival_steady_ns': time.monotonic_ns(), 'k_commanded': run.k_commanded,
                'compute_time_s': values.get('compute_time_s')})
        if not self.lockstep:
            run.apply(estimate)
        elif self.state == 'waiting_for_estimate':
            self._advance()

    def _check_wait(self) -> None:
        run = self.run
        if self.state != 'waiting_for_estimate' or STEADY.now().nanoseconds < run.wait_until:
            return
        self.get_logger().error(f'no estimate after {self.own("estimate_timeout_s")} s; '
                                'going on without it')
        for n in run.due_windows(run.k_commanded):
            run.arrived.setdefault(n, None)
        self._advance()

    # ------------------------------------------------------------------ the loop
    def _advance(self) -> None:
        """Command and observe as far as the inputs allow (the offline loop, per sample)."""
        run = self.run
        while True:
            if run.k_commanded == run.k_observed:
                if run.k_stop is not None and run.k_commanded >= run.k_stop:
                    self._finish()
                    return
                missing = [n for n in run.due_windows(run.k_commanded) if n not in run.arrived]
                if missing and self.lockstep:
                    if self.state != 'waiting_for_estimate':
                        self.state = 'waiting_for_estimate'
                        run.wait_until = (STEADY.now().nanoseconds + int(
                            self.own('estimate_timeout_s') * contract.NS_PER_S))
                        self._publish_status()
                    return
                self.state = 'running'
                if self.lockstep:
                    for n in run.due_windows(run.k_commanded):
                        run.apply(run.arrived.get(n))
                torque, _ = run.ctrl.command_run(1)
                if not math.isfinite(torque):
                    run.command_non_finite += 1
                    torque = 0.0
                self._cmd_pub.publish(contract.command_cdr(
                    contract.sample_time_ns(run.start_ns, run.k_commanded, run.rate_hz),
                    torque))
                run.commanded(1)
                self._publish_status()
            elif run.k_observed in run.pending:
                if run.observe_one(run.pending.pop(run.k_observed)):
                    self.get_logger().warning(
                        f'measured root moment above the allowable level at sample '
                        f'{run.limit.exceeded_at} (moving mean {run.limit.peak_ratio:.3f} x '
                        f'{run.limit.allowable_n_m:g} N m): flag {LIMIT_FLAG}')
                    self._publish_status()
            else:
                return

    def _finish(self) -> None:
        self.state = 'done'
        self._publish_status()
        self.get_logger().info(f'maneuver done: {self.run.k_stop} samples, flags '
                               f'{list(self.run.status().flags)}')

    # ------------------------------------------------------------------ status
    def _status_values(self, status) -> dict:
        run = self.run
        values = {'state': self.state}
        if run is None:
            return values
        values.update({'controller': run.name,
                       'estimator': run.cfg.estimator.name if run.is_adl else None,
                       'maneuver_start_ns': run.start_ns, 'samples': run.k_stop})
        values.update(dataclasses.asdict(status))
        values['estimates_applied_omega_1_rad_s'] = [e.omega_1_rad_s for e in run.applied]
        values['inputs'] = run.inputs()
        return values

    def _publish_status(self) -> None:
        """Publish the status if anything but the sample index changed (checked per sample)."""
        run = self.run
        # Checked on every sample: compare what the status is made of (the generator's own
        # status and the run's counters and flags), and build the status only on a change.
        core = run.ctrl.status() if run is not None else None
        key = (self.state,
               None if run is None else (run.start_ns, run.k_stop, len(run.applied),
                                         tuple(run.inputs().values()), run.timed_out,
                                         run.failed, run.limit.exceeded),
               None if core is None else tuple(getattr(core, name) for name in _STATUS_KEYS))
        if key == self._last_status:
            return
        self._last_status = key
        status = run.status() if run is not None else None
        values = self._status_values(status)
        flags = values.get('flags') or ()
        level = DiagnosticStatus.WARN if flags else DiagnosticStatus.OK
        message = values['state'] + (f', phase {values["phase"]}' if 'phase' in values else '')
        stamp = (contract.sample_time_ns(run.start_ns, run.k_commanded, run.rate_hz)
                 if run is not None and run.start_ns is not None
                 else self.get_clock().now().nanoseconds)
        self._status_pub.publish(conversions.diagnostic_array(
            stamp, 'controller/status', values, level, message))


#: ControllerStatus fields whose change is published (``sample`` changes every sample).
_STATUS_KEYS = tuple(f.name for f in dataclasses.fields(ControllerStatus) if f.name != 'sample')


class _Run(ManeuverSession):
    """One maneuver: the core session and the node's input bookkeeping."""

    def __init__(self, cfg, name: str):
        super().__init__(cfg, name)
        self.rate_hz = cfg.maneuver.sample_rate_hz
        self.start_ns = None
        self.arrived: dict = {}
        self.pending: dict = {}
        self.wait_until = 0
        self.tracker = StreamTracker(self.rate_hz)
        self.guard = SampleGuard([None, None, None])
        self.last_received = (-1, None)
        self.filled = 0
        self.command_non_finite = 0
        self.jumps: dict = {}
        self.jumps_at_start = 0

    def inputs(self) -> dict:
        """Counters of the bad input seen in this maneuver (and clock jumps back)."""
        counts = dict(self.tracker.counts)
        counts.update({'rejected_' + k: v for k, v in self.guard.counts.items()})
        counts['filled'] = self.filled
        counts['command_non_finite'] = self.command_non_finite
        counts['time_jumps_backward'] = (self.jumps.get('time_jumps_backward', 0)
                                         - self.jumps_at_start)
        return counts

    def observe_one(self, measurement: Measurement) -> bool:
        """Feed one measurement; True if it first showed the allowable moment exceeded."""
        before = self.limit.exceeded
        self.observe(measurement)
        return self.limit.exceeded and not before

    def status(self):
        counts = self.inputs()
        return super().status(tuple(flag for flag, keys in _INPUT_FLAGS
                                    if any(counts[key] for key in keys)))


#: Status flags raised by the input counters of :meth:`_Run.inputs`.
_INPUT_FLAGS = (('measurements_missing', ('missing',)),
                ('measurements_rejected', ('rejected_non_finite', 'rejected_spike')),
                ('measurements_stale', ('stale',)),
                ('rate_mismatch', ('rate_mismatch',)),
                ('time_jump_backward', ('time_jumps_backward',)),
                ('command_non_finite', ('command_non_finite',)))


def _measurement(values: tuple) -> Measurement:
    angle, rate, moment = values
    return Measurement(gauge_v=NAN_ARRAY, root_moment_n_m=np.array([moment]),
                       hub_angle_rad=np.array([angle]), hub_rate_rad_s=np.array([rate]))


main = main_for(AdlControllerNode)

if __name__ == '__main__':
    main()
