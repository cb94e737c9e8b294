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
omega_1 in use, t*, the estimates applied, flags.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import WrenchStamped
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from adl_slew.core.controllers import ControllerStatus, TStarDetector, make_controller
from adl_slew.core.params import CONTROLLERS, estimation_window_ends
from adl_slew.core.plant import modal_model
from adl_slew.core.sensors import Measurement
from adl_slew.core.simulate import MAX_MANEUVER_S

from . import contract, conversions
from .base import STEADY, TestbedNode, choice_parameter, main_for, range_parameter
from .plant_sim import MODES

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
    )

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
        self._publish_status()

    # ------------------------------------------------------------------ start
    def _on_start(self, request, response):
        if self.state in ('starting', 'running', 'waiting_for_estimate'):
            response.success = False
            response.message = f'a maneuver is already {self.state.replace("_", " ")}'
            return response
        self.run = _Run(self.cfg, self.own('controller_name'))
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
        if self.state == 'starting':
            # Start on a fresh sample: a backlog (this node late after start-up, say) would
            # put the first command a long way into the past.
            lag_ns = self.get_clock().now().nanoseconds - stamp
            if lag_ns > START_MAX_LAG_S * 1e9 and STEADY.now().nanoseconds < run.wait_until:
                return
            if lag_ns > START_MAX_LAG_S * 1e9:
                self.get_logger().warning(f'starting on a sample {lag_ns / 1e6:.0f} ms old: '
                                          'this graph does not keep up with the sample rate')
            run.start_ns = stamp + int(round(conversions.NS_PER_S / run.rate_hz))
            self.state = 'running'
            self._advance()
            return
        k = conversions.sample_index(stamp, run.start_ns, run.rate_hz)
        if k < run.k_observed or k in run.pending:
            return  # before the start, or repeated
        run.pending[k] = Measurement(gauge_v=NAN_ARRAY, root_moment_n_m=np.array([moment]),
                                     hub_angle_rad=np.array([angle]),
                                     hub_rate_rad_s=np.array([rate]))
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
            estimate = conversions.estimate_from_values(values)
        else:
            estimate = None
            self.get_logger().warning(f'estimator failed: {msg.status[0].message}')
        run.arrived[n] = estimate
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
                            self.own('estimate_timeout_s') * conversions.NS_PER_S))
                        self._publish_status()
                    return
                self.state = 'running'
                if self.lockstep:
                    for n in run.due_windows(run.k_commanded):
                        run.apply(run.arrived.get(n))
                torque, _ = run.ctrl.command_run(1)
                self._cmd_pub.publish(conversions.command_cdr(
                    conversions.sample_time_ns(run.start_ns, run.k_commanded, run.rate_hz),
                    torque))
                run.k_commanded += 1
                self._publish_status()
            elif run.k_observed in run.pending:
                run.observe(run.pending.pop(run.k_observed))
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
        return values

    def _publish_status(self) -> None:
        """Publish the status if anything but the sample index changed (checked per sample)."""
        run = self.run
        status = run.status() if run is not None else None
        key = (self.state, None if run is None else (run.start_ns, run.k_stop, len(run.applied)),
               None if status is None else tuple(getattr(status, name) for name in _STATUS_KEYS))
        if key == self._last_status:
            return
        self._last_status = key
        values = self._status_values(status)
        flags = values.get('flags') or ()
        level = DiagnosticStatus.WARN if flags else DiagnosticStatus.OK
        message = values['state'] + (f', phase {values["phase"]}' if 'phase' in values else '')
        stamp = (conversions.sample_time_ns(run.start_ns, run.k_commanded, run.rate_hz)
                 if run is not None and run.start_ns is not None
                 else self.get_clock().now().nanoseconds)
        self._status_pub.publish(conversions.diagnostic_array(
            stamp, 'controller/status', values, level, message))


#: ControllerStatus fields whose change is published (``sample`` changes every sample).
_STATUS_KEYS = tuple(f.name for f in dataclasses.fields(ControllerStatus) if f.name != 'sample')


class _Run:
    """One maneuver: the core generator and the bookkeeping of the offline loop."""

    def __init__(self, cfg, name: str):
        self.cfg = cfg
        self.name = name
        self.is_adl = name == 'adl'
        self.rate_hz = cfg.maneuver.sample_rate_hz
        self.ctrl = make_controller(name, cfg, modal_model(cfg.plant))
        ctl = cfg.controller
        self.detector = TStarDetector(ctl.trigger_fraction * ctl.allowable_root_moment_n_m)
        self.latency = int(round(ctl.estimate_latency_s * self.rate_hz))
        self.residual = int(round(cfg.maneuver.residual_window_s * self.rate_hz))
        self.k_max = int(MAX_MANEUVER_S * self.rate_hz)
        self.start_ns = None
        self.k_commanded = 0
        self.k_observed = 0
        self.k_stop = None
        self.timed_out = False
        self.windows: list = []
        self.arrived: dict = {}
        self.applied: list = []
        self.failed = False
        self.pending: dict = {}
        self.wait_until = 0

    def due_windows(self, k: int) -> list:
        """Estimator windows whose result must be applied before the command of sample k."""
        return [n for n in self.windows if n + self.latency == k]

    def apply(self, estimate) -> None:
        """Hand an estimate (None: the estimator failed) to the generator."""
        if estimate is None:
            self.failed = True
            return
        self.applied.append(estimate)
        self.ctrl.apply_estimate(estimate)

    def observe(self, measurement: Measurement) -> None:
        self.ctrl.observe(measurement)
        if self.is_adl and self.detector.k_star is None:
            self.detector.observe(measurement.root_moment_n_m)
            if self.detector.k_star is not None:
                self.windows = estimation_window_ends(self.detector.k_star,
                                                      self.cfg.estimator, self.cfg.maneuver.dt_s)
        self.k_observed += 1
        if self.k_stop is None and self.ctrl.finished:
            self.k_stop = self.k_observed + self.residual
        elif self.k_stop is None and self.k_observed >= self.k_max:
            self.k_stop = self.k_observed
            self.timed_out = True

    def status(self):
        status = self.ctrl.status()
        extra = (('timeout',) if self.timed_out else ()) + (
            ('estimator_failed',) if self.failed else ())
        return dataclasses.replace(status, flags=tuple(status.flags) + extra)


main = main_for(AdlControllerNode)

if __name__ == '__main__':
    main()
