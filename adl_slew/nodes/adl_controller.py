"""``adl_controller``: the command generators of the core (every controller of the registry).

A maneuver starts on ``~/start`` (``std_srvs/Trigger``). The node then runs the core's
:class:`~adl_slew.core.maneuver.PlanningSession`: it publishes the complete torque plan of the
maneuver at once (``torque_plan``, :mod:`adl_slew.core.plan`), observes every measurement in
sample order, applies each estimate (``estimate``, for ``adl``) before sample ``n + L`` (n the
estimator's window length, L = ``controller.estimate_latency_s``, or
``last_estimate_latency_s`` for the last refinement), and publishes a revision
whenever a decision changes the plan. Every decision changes the plan no earlier than
``controller.plan_lead_s`` after the last sample it is based on, so a revision reaches the
driver in time whenever the transport is faster than that. Nothing waits on a per-sample
reply: the 1 kHz streams are one-way. The maneuver ends ``maneuver.residual_window_s`` after
the command has gone to zero for good (or after ``MAX_MANEUVER_S``, flag ``timeout``).

``mode``:

``lockstep`` (simulation only; needs ``use_sim_time``)
    The plan starts at the current (simulation) time; the node publishes on
    ``torque_plan/final_until`` how far the plan is final, so the plant runs ahead up to
    there, and waits for the estimate due at sample n + L (the plant then waits too) for at
    most ``estimate_timeout_s`` of wall time: the run equals the offline simulation.
``realtime`` (hardware)
    The plan starts ``plan_lead_s`` plus two samples after the driver's current sample, as
    the next fresh measurement (at most ``START_MAX_LAG_S`` old, or the newest one after
    ``START_TIMEOUT_S``) and its age tell it; an estimate that has arrived by sample n + L
    is applied there, one that arrives later is applied on arrival (counted,
    ``estimates_late``). A controller more than the lead behind the driver's clock replans
    only on its own decisions (``behind_samples`` in the status's ``plan``). A revision
    that reached the driver late shows in the applied torque the measurements carry; once
    the driver is back on the plan, ADL re-times its hold for the first coast the driver
    really executed (``first_half_retimed``).

The status (``controller/status``, latched) is published when it changes (checked every
``STATUS_CHECK_SAMPLES`` samples, at every revision and every change of state): state
(``idle``, ``starting``, ``running``, ``waiting_for_estimate``, ``done``), phase, switch times,
DL, A3, the omega_1 in use, t*, the estimates applied, flags, the input counters (``inputs``)
and the plan counters (``plan``: revisions published, replans).

Faults (defined behaviour; each flagged in the status and counted in ``inputs``):

- no estimate (estimator dead or silent): the core commits with the model's omega_1 x
  ``controller.fallback_margin_ratio`` at the sample its own t2 falls on, less the lead, so
  the fallback is never late (``fallback_model``); in lockstep the controller first waits
  ``estimate_timeout_s`` of wall time (``estimator_failed``), then the same;
- an estimate after t2 would have come: the core's ``estimate_late`` (t2 as early as the lead
  allows, A3 and t3 recomputed) or, after the fallback, ``estimate_after_commit``;
- measurements: stale (older than ``max_age_s``), repeated or older ones (also after a jump
  back of the clock, ``time_jump_backward``) are ignored; non-finite values and moment
  spikes are replaced by the last accepted measurement (``measurements_rejected``); lost
  samples are filled by linear interpolation between their neighbours once the next one
  arrives (``measurements_missing``), so the session never waits for a sample that will not
  come; a stamp spacing that is not a whole number of sample periods sets ``rate_mismatch``;
- a plan the core made that the driver would refuse (never seen) is not published
  (``plan_invalid``); the driver keeps the last valid one, which is complete.
- ``controller.dl_ratio`` outside the feasible band of eq (18) for the model's frequency
  ratio and ``controller.trigger_fraction`` is refused at start and on set.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from adl_slew import contract
from adl_slew.core.controllers import CONTROLLERS, ControllerStatus
from adl_slew.core.guards import (LIMIT_FLAG, RESIDUAL_FLAG, UNVERIFIED_FLAG, SampleGuard,
                                  StreamTracker, interpolate)
from adl_slew.core.maneuver import MAX_AHEAD_SAMPLES, PlanningSession, check_adl_feasible
from adl_slew.core.plant import modal_model
from adl_slew.core.sensors import Measurement

from . import conversions
from .base import (INPUT_PARAMETERS, MODES, REALTIME_PARAMETERS, STEADY, TestbedNode,
                   choice_parameter, input_tracker, main_for, range_parameter,
                   watch_time_jumps)

NAN_ARRAY = np.array([np.nan])
#: Real-time mode: the plan starts after a measurement at most this old [s], waiting for one
#: at most START_FRESH_S [s] (then on the next one); no measurement at all within
#: START_TIMEOUT_S of the arming aborts the maneuver (it would start whenever one came). On
#: a machine running two test suites beside the graph the sensor chain lagged 1-3 s.
START_MAX_LAG_S = 0.010
START_FRESH_S = 2.0
START_TIMEOUT_S = 10.0
#: While running, the status is checked for a change every this many samples (and at every
#: revision): building its key costs more than the rest of a sample's work.
STATUS_CHECK_SAMPLES = 10
#: Lost measurements are filled by interpolation up to this many in a row (a maneuver's
#: longest, MAX_MANEUVER_S); a longer gap aborts the maneuver [samples]. A blackout of the
#: chain is filled: on a machine running two test suites beside the graph the sensor chain
#: dropped 323 samples as stale, and aborting (torque off mid-slew) is worse for the beam
#: than the complete plan the driver already has.
MAX_FILL_SAMPLES = 60_000
#: The driver must answer driver/arm within this long [s].
ARM_TIMEOUT_S = 10.0
#: States in which a maneuver is under way (``arming`` comes before them; ``done``,
#: ``aborted`` and ``refused`` end one, ``idle`` is before the first).
ACTIVE = ('starting', 'running', 'waiting_for_estimate')


class AdlControllerNode(TestbedNode):
    """The command generator; see the module docstring."""

    node_name = contract.CONTROLLER
    # The sensors group gives the noise level of the limit monitor.
    groups = ('plant', 'sensors', 'maneuver', 'controller', 'estimator')
    own_parameters = (
        choice_parameter('controller_name', 'adl', 'Command generator of the next '
                         'maneuver', CONTROLLERS, read_only=False),
        choice_parameter('mode', 'auto',
                         'lockstep: the plan starts at the driver\'s next sample, the plant '
                         'runs as far as it is final and the controller waits for estimates '
                         '(simulation only, needs use_sim_time; the run equals the offline '
                         'one); realtime: the plan starts on the next fresh measurement, never '
                         'wait (hardware); auto: the mode the driver says in its arm reply',
                         ('auto',) + MODES),
        range_parameter('estimate_timeout_s', 30.0,
                        'Lockstep mode: longest wait for an estimate, in wall-clock time; '
                        'then the controller goes on without it (flag estimator_failed) '
                        '[s]', 0.0, 3600.0, low_open=True, read_only=False),
    ) + INPUT_PARAMETERS + REALTIME_PARAMETERS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.lockstep = self.own('mode') == 'lockstep'
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        if self.lockstep and not self._sim_time:
            # The plan is stamped with this node's clock, which must be the plant's.
            raise ValueError("mode = 'lockstep' needs use_sim_time = true (the simulation "
                             'time plant_sim publishes on /clock)')
        modal_model(self.cfg.plant)  # computed once now rather than in the first ~/start
        self._plan_pub = self.contract_publisher(contract.TORQUE_PLAN, JointTrajectory)
        # Lockstep only; made in every mode but auto's lockstep needs it matched before it runs.
        self._final_pub = (self.contract_publisher(contract.FINAL_UNTIL, Time)
                           if self.own('mode') != 'realtime' else None)
        self._status_pub = self.contract_publisher(contract.STATUS, DiagnosticArray)
        self.contract_subscription(contract.MEASUREMENT, JointState, self._on_measurement,
                                   raw=True)
        self.contract_subscription(contract.ESTIMATE, DiagnosticArray, self._on_estimate)
        self.contract_subscription(contract.DRIVER_STATE, DiagnosticArray,
                                   self._on_driver_state)
        self._arm_client = self.create_client(Trigger, contract.ARM_SERVICE)
        self._stop_client = self.create_client(Trigger, contract.STOP_SERVICE)
        self.create_service(Trigger, '~/' + contract.START_SERVICE, self._on_start)
        self.create_service(Trigger, '~/' + contract.ABORT_SERVICE, self._on_abort)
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
        if self.state in ACTIVE + ('arming',):
            response.success = False
            response.message = f'a maneuver is already {self.state.replace("_", " ")}'
            return response
        if not self._arm_client.service_is_ready():
            response.success = False
            response.message = (f'no driver: {self._arm_client.srv_name} is not available '
                                '(is plant_sim or the hardware driver running in this '
                                'namespace and domain?)')
            return response
        # The values of this maneuver are fixed now: later parameter changes apply to the next.
        self.run = _Run(self.cfg, self.own('controller_name'))
        self.run.jumps, self.run.jumps_at_start = self.jumps, self.jumps['time_jumps_backward']
        self.run.tracker = input_tracker(self, self.run.rate_hz)
        self.run.guard = SampleGuard([None, None, self.own('spike_limit_n_m')],
                                     self.own('spike_max_rejects'))
        self.state = 'arming'
        self.run.wait_until = STEADY.now().nanoseconds + int(ARM_TIMEOUT_S * 1e9)
        run = self.run
        future = self._arm_client.call_async(Trigger.Request())
        future.add_done_callback(lambda f: self._on_armed(run, f))
        self._publish_status()
        response.success = True
        response.message = (f'{run.name} maneuver ({run.cfg.maneuver.slew_angle_deg:g} deg): '
                            'arming the driver; follow controller/status')
        self.log.info(response.message)
        return response

    def _on_armed(self, run, future) -> None:
        """The driver's arm reply: check it against this maneuver, then start the plan."""
        if run is not self.run or self.state != 'arming':
            if future.done() and future.result() is not None and future.result().success:
                self._stop_driver('arm reply after this maneuver was given up')
            return
        reply = future.result()
        if reply is None or not reply.success:
            self._give_up('refused', 'driver/arm refused: '
                          + (reply.message if reply is not None else 'no reply'), stop=False)
            return
        try:
            armed = json.loads(reply.message)
            run.arming_id = str(armed['arming_id'])
            driver_mode = armed['mode']
            limits = armed['limits']
            counts = int(armed['encoder_counts'])
        except (ValueError, KeyError, TypeError) as exc:
            self._give_up('refused', f'driver/arm reply not understood ({exc!r}): '
                          f'{reply.message[:200]!r}')
            return
        mode = self.own('mode')
        if mode != 'auto' and mode != driver_mode:
            self._give_up('refused', f'mode = {mode!r} but the driver runs {driver_mode!r}; '
                          f'start {contract.CONTROLLER} with mode:={driver_mode} (or auto)')
            return
        if driver_mode == 'lockstep' and not self._sim_time:
            self._give_up('refused', 'the driver runs lockstep (simulation time on /clock): '
                          f'start {contract.CONTROLLER} with use_sim_time:=true')
            return
        if driver_mode == 'lockstep' and self._final_pub is None:
            self._give_up('refused', "the driver runs lockstep but mode = 'realtime'")
            return
        self.lockstep = driver_mode == 'lockstep'
        # The maneuver slews from where the hub stands: the session sees angles from there.
        rad_per_count = 2.0 * math.pi / run.cfg.sensors.encoder_counts_per_rev
        run.angle_start_rad = counts * rad_per_count
        problem = _check_against_driver(run.cfg, run.angle_start_rad, limits)
        if problem is not None:
            self._give_up('refused', problem)
            return
        self.log.info(f'driver armed ({run.arming_id}, {driver_mode})')
        if self.lockstep:
            # The plant waits at its next sample: the plan starts there.
            self._begin(int(armed['next_sample_stamp_ns']))
        else:
            self.state = 'starting'
            run.min_stamp = int(armed.get('next_sample_stamp_ns') or 0)
            now = STEADY.now().nanoseconds
            run.wait_until = now + int(START_FRESH_S * 1e9)
            run.start_deadline = now + int(START_TIMEOUT_S * 1e9)
            self._publish_status()

    def _give_up(self, state: str, reason: str, stop: bool = True) -> None:
        """End the maneuver under way as ``refused`` or ``aborted``; the driver is stopped."""
        run = self.run
        run.reason = reason
        self.state = state
        if stop:
            self._stop_driver(reason)
        self.log.error(f'maneuver {state}: {reason}')
        self._publish_status()

    def _stop_driver(self, why: str) -> None:
        if self._stop_client.service_is_ready():
            self._stop_client.call_async(Trigger.Request())
        else:
            self.log.error(f'cannot stop the driver ({why}): {self._stop_client.srv_name} '
                           'is not available')

    def _on_abort(self, request, response):
        if self.state not in ACTIVE + ('arming',):
            response.success = False
            response.message = f'no maneuver under way (state {self.state})'
            return response
        self._give_up('aborted', 'abort requested (~/abort)')
        response.success = True
        response.message = 'maneuver aborted; driver stop requested'
        return response

    def _on_driver_state(self, msg: DiagnosticArray) -> None:
        """The driver ended this maneuver's arming (a stop, a hard limit, expiry): abort."""
        run = self.run
        if run is None or self.state not in ACTIVE or not msg.status:
            return
        try:
            values = conversions.diagnostic_values(msg)
        except ValueError:
            run.bad_messages += 1
            return
        if values.get('arming_id') != run.arming_id or values.get('state') != 'idle':
            return
        ended = values.get('ended')
        if ended in (None, 'completed'):
            return  # the plan has run out: the controller observes the residual window
        detail = values.get('hard_limit') if ended == 'hard_limit' else None
        self._give_up('aborted', f'the driver ended the arming: {ended}'
                      + (f' ({detail["reason"]})' if detail else ''), stop=False)

    def _begin(self, origin_ns: int, first_plan=None) -> None:
        """Start the plan at ``origin_ns`` (sample 0): publish the complete first plan."""
        run = self.run
        run.start_ns = origin_ns
        self.state = 'running'
        self._publish_plan(run.first_plan() if first_plan is None else first_plan)
        self._publish_final_until()
        self._publish_status()

    # ------------------------------------------------------------------ inputs
    def _on_measurement(self, data: bytes) -> None:
        run = self.run
        if run is None or self.state not in ACTIVE:
            return
        try:
            stamp, angle, rate, moment, applied = conversions.read_joint_state_values_cdr(data)
        except ValueError as exc:
            run.bad_messages += 1
            self.log.error(f'bad measurement ignored: {exc}', throttle_duration_sec=1.0)
            return
        if self.state == 'starting' and stamp < run.min_stamp:
            return  # sampled before the arming
        angle -= run.angle_start_rad
        missing = run.tracker.accept(stamp, self.get_clock().now().nanoseconds)
        if run.tracker.clock_offset_ns is not None:
            self.note_stream_clock(run.tracker, contract.MEASUREMENT.name)
        if missing is None:
            self.log.warning(f'measurement at t = {stamp / 1e9:.6f} s ignored '
                             f'(stale, older or repeated: {run.tracker.counts})',
                             throttle_duration_sec=1.0)
            self._publish_status()
            return
        (angle, rate, moment), reason = run.guard.check((angle, rate, moment), missing)
        if reason is not None:
            self.log.warning(f'measurement at t = {stamp / 1e9:.6f} s rejected '
                             f'({reason}); holding the last accepted one',
                             throttle_duration_sec=1.0)
        values = (angle, rate, moment)
        if self.state == 'starting':
            # Start on a fresh sample: a backlog (this node late after start-up, say) would
            # put the plan's start a long way into the past.
            run.seen_after_arm += 1
            lag_ns = self.get_clock().now().nanoseconds - stamp
            if lag_ns > START_MAX_LAG_S * 1e9 and STEADY.now().nanoseconds < run.wait_until:
                return
            if lag_ns > START_MAX_LAG_S * 1e9:
                self.log.warning(f'starting on a sample {lag_ns / 1e6:.0f} ms old: '
                                 'this graph does not keep up with the sample rate')
            # The first plan is made before its origin is chosen (flying the generator's
            # copy over the whole maneuver takes a while), and the plan starts the lead (and
            # two samples) ahead of the driver's clock as this node sees it then, on the
            # sample grid of the measurement: in time even when the measurements arrive late
            # or the plan took long to make.
            first = run.first_plan()
            lag_ns = self.get_clock().now().nanoseconds - stamp
            dt_ns = contract.NS_PER_S / run.rate_hz
            ahead = run.lead + 2 + max(0, math.ceil(lag_ns / dt_ns))
            self._begin(stamp + round(ahead * dt_ns), first)
            # This sample is the neighbour a lost sample 0 is filled from.
            run.last_received = (-ahead, values)
            return
        k = contract.sample_index(stamp, run.start_ns, run.rate_hz)
        if k < run.k_observed or k in run.pending:
            return  # before the start, or repeated
        last_k, last = run.last_received
        first = max(run.k_observed, last_k + 1)
        if k - max(last_k, run.k_observed - 1) - 1 > MAX_FILL_SAMPLES:
            # Not interpolated across: a gap this long is not a blackout of the chain (a
            # forged stamp; the input tracker holds a lone far stamp back already), and
            # filling it would allocate without bound.
            self._give_up('aborted', f'measurement at t = {stamp / 1e9:.6f} s is '
                          f'{k - last_k - 1} samples after the last one; at most '
                          f'{MAX_FILL_SAMPLES} lost samples are filled')
            return
        if k > first and last is not None:
            # Samples lost: filled between the neighbours, so the session does not wait.
            for j, filled in zip(range(last_k + 1, k), interpolate(last, values, k - last_k - 1)):
                if j >= run.k_observed and j not in run.pending:
                    run.pending[j] = (_measurement(filled), None)
                    run.filled += 1
        run.last_received = (k, values)
        # The torque the driver applied over this sample (NaN if it does not say): what the
        # contingency plans are flown from, which differs from the command when a revision
        # arrived late (real time).
        run.pending[k] = (_measurement(values), applied)
        self._advance()

    def _on_estimate(self, msg: DiagnosticArray) -> None:
        run = self.run
        if run is None or not run.is_adl or not msg.status:
            return
        try:
            values = conversions.diagnostic_values(msg)
        except ValueError as exc:
            run.bad_messages += 1
            self.log.error(f'bad estimate ignored: {exc}', throttle_duration_sec=1.0)
            return
        if values.get('maneuver_start_ns') != run.start_ns:
            return  # latched from an earlier maneuver, or before this one started
        n = values.get('n_samples')
        if msg.status[0].level == DiagnosticStatus.OK:
            estimate = contract.estimate_from_values(values)
        else:
            estimate = None
            self.log.warning(f'estimator failed: {msg.status[0].message}')
        run.arrived[n] = estimate
        if self.timing is not None:
            # Benchmark timing: when each estimate arrived, against the sample observed.
            self.timing.setdefault('estimates', []).append({
                'maneuver_start_ns': run.start_ns, 'n_samples': n,
                'arrival_steady_ns': time.monotonic_ns(), 'k_observed': run.k_observed,
                'compute_time_s': values.get('compute_time_s')})
        due = run.due_at(n) if isinstance(n, int) else None
        if not self.lockstep and due is not None and due < run.k_observed:
            # Real time: later than the model of the latency; applied now.
            run.estimates_late += 1
            run.applied_windows.add(n)
            run.apply(estimate)
        if self.state == 'waiting_for_estimate' or not self.lockstep:
            self._advance()

    def _check_wait(self) -> None:
        run = self.run
        if (self.state == 'starting' and not run.seen_after_arm
                and STEADY.now().nanoseconds >= run.start_deadline):
            self._give_up('aborted', f'no measurement within {START_TIMEOUT_S:g} s of the '
                          'arming: the maneuver is not started (is the sensor chain '
                          'running?); it would start late, whenever one came')
            return
        if run is None or STEADY.now().nanoseconds < run.wait_until:
            return
        if self.state == 'arming':
            self._give_up('refused', f'the driver did not answer driver/arm within '
                          f'{ARM_TIMEOUT_S:g} s')
            return
        if self.state != 'waiting_for_estimate':
            return
        self.log.error(f'no estimate after {self.own("estimate_timeout_s")} s; '
                       'going on without it')
        for n in run.due_windows(run.k_observed):
            run.arrived.setdefault(n, None)
        self._advance()

    # ------------------------------------------------------------------ the session
    def _advance(self) -> None:
        """Observe the pending measurements in sample order, as far as the inputs allow."""
        run = self.run
        while self.state in ('running', 'waiting_for_estimate') and run.k_observed in run.pending:
            due = [n for n in run.due_windows(run.k_observed) if n not in run.applied_windows]
            if self.lockstep and any(n not in run.arrived for n in due):
                if self.state != 'waiting_for_estimate':
                    self.state = 'waiting_for_estimate'
                    run.wait_until = (STEADY.now().nanoseconds + int(
                        self.own('estimate_timeout_s') * contract.NS_PER_S))
                    self._publish_status()
                return
            self.state = 'running'
            for n in due:
                if n in run.arrived:
                    run.applied_windows.add(n)
                    run.apply(run.arrived[n])
            exceeded, unverified = run.limit.exceeded, run.limit.unverified
            # Real time: the next sample the driver executes, by this node's clock (the
            # driver stamps its samples on the same clock).
            clock = None if self.lockstep else math.floor(
                (self.get_clock().now().nanoseconds - run.start_ns) * run.rate_hz
                / contract.NS_PER_S) + 1
            if self.timing is not None and run.k_observed % 10 == 0:
                # Benchmark timing: when every 10th sample was observed (lag behind the driver).
                self.timing.setdefault('observed', []).append(
                    [run.start_ns, run.k_observed, time.monotonic_ns()])
            measurement, applied = run.pending.pop(run.k_observed)
            revision = run.step(measurement, applied, clock)
            if revision is not None:
                self._publish_plan(revision)
            if run.limit.exceeded and not exceeded:
                self.log.warning(
                    f'measured root moment above the allowable level at sample '
                    f'{run.limit.exceeded_at} (moving means of {run.limit.window} and '
                    f'{run.limit.long_window} samples up to {run.limit.peak_ratio:.3f} and '
                    f'{run.limit.long_peak_ratio:.3f} x {run.limit.allowable_n_m:g} N m): '
                    f'flag {LIMIT_FLAG}')
            elif run.limit.unverified and not unverified and not run.limit.exceeded:
                self.log.warning(
                    f'measured root moment within the gauge noise of the allowable level at '
                    f'sample {run.limit.unverified_at} (moving mean of {run.limit.long_window} '
                    f'samples up to {run.limit.long_peak_ratio:.3f} x '
                    f'{run.limit.allowable_n_m:g} N m, above '
                    f'{run.limit.unverified_threshold_n_m / run.limit.allowable_n_m:.3f} x): '
                    f'that the structure stayed within its limit cannot be verified: flag '
                    f'{UNVERIFIED_FLAG}')
            self._publish_final_until()
            if run.done:
                self._finish()
                return
            if (revision is not None or run.k_observed % STATUS_CHECK_SAMPLES == 0
                    or run.limit.exceeded != exceeded or run.limit.unverified != unverified):
                self._publish_status()

    def _publish_plan(self, plan) -> None:
        run = self.run
        try:
            plan.check(run.cfg.plant.max_torque_n_m)
        except ValueError as exc:
            run.plan_invalid += 1
            self.log.error(f'plan not published: {exc}')
            return
        self._plan_pub.publish(contract.plan_cdr(run.start_ns, plan, run.rate_hz,
                                                 run.arming_id))
        run.revisions += 1
        if self.timing is not None:
            self.timing.setdefault('revisions', []).append({
                'maneuver_start_ns': run.start_ns, 'first_sample': plan.first,
                'k_observed': run.k_observed, 'publish_steady_ns': time.monotonic_ns()})

    def _publish_final_until(self) -> None:
        run = self.run
        if self._final_pub is None:
            return
        final = run.final_until()
        step, ahead = ((run.final_step, run.lead) if run.deciding
                       else (MAX_AHEAD_SAMPLES // 4, MAX_AHEAD_SAMPLES))
        # Limited by the end of the maneuver rather than by the look-ahead: publish it now.
        at_end = final < run.k_observed + ahead
        if final - run.final_published >= step or (at_end and final > run.final_published):
            run.final_published = final
            self._final_pub.publish(conversions.to_time(
                contract.sample_time_ns(run.start_ns, final, run.rate_hz)))

    def _finish(self) -> None:
        self.state = 'done'
        self._publish_status()
        check = self.run.residual_check
        if check.exceeded:
            self.log.warning(
                f'residual vibration {check.residual_ratio:.3f} x {check.allowable_n_m:g} N m '
                f'(measured over the first {check.samples} samples of the residual window), '
                f'above controller.residual_tolerance_ratio = {check.tolerance_ratio:g}: '
                f'flag {RESIDUAL_FLAG}')
        self.log.info(f'maneuver done: {self.run.k_stop} samples, flags '
                      f'{list(self.run.status().flags)}')

    # ------------------------------------------------------------------ status
    def _status_values(self, status) -> dict:
        run = self.run
        values = {'state': self.state}
        if run is None:
            return values
        values.update({'controller': run.name,
                       'estimator': run.cfg.estimator.name if run.is_adl else None,
                       'maneuver_start_ns': run.start_ns, 'samples': run.k_stop,
                       'arming_id': run.arming_id, 'reason': run.reason,
                       'hub_angle_start_rad': run.angle_start_rad,
                       'run_config': _run_config(run.cfg)})
        values.update(dataclasses.asdict(status))
        values['estimates_applied_omega_1_rad_s'] = [e.omega_1_rad_s for e in run.applied]
        values['inputs'] = run.inputs()
        # Samples observed more than the lead behind the driver (real time), not part of the
        # change key: it would publish the status at every such sample.
        values['plan'] = dict(run.plan_counts(), behind_samples=run.behind_samples)
        return values

    def _publish_status(self) -> None:
        """Publish the status if anything but the sample index changed (checked per sample)."""
        run = self.run
        # Checked on every sample: compare what the status is made of (the generator's own
        # status and the run's counters and flags), and build the status only on a change.
        core = run.ctrl.status() if run is not None else None
        key = (self.state,
               None if run is None else (run.start_ns, run.arming_id, run.k_stop,
                                         len(run.applied),
                                         tuple(run.inputs().values()), run.timed_out,
                                         run.failed, run.limit.exceeded, run.limit.unverified,
                                         tuple(run.plan_counts().values())),
               None if core is None else tuple(getattr(core, name) for name in _STATUS_KEYS))
        if key == self._last_status:
            return
        self._last_status = key
        status = run.status() if run is not None else None
        values = self._status_values(status)
        flags = values.get('flags') or ()
        level = DiagnosticStatus.WARN if flags else DiagnosticStatus.OK
        message = values['state'] + (f', phase {values["phase"]}' if 'phase' in values else '')
        stamp = (contract.sample_time_ns(run.start_ns, run.k_observed, run.rate_hz)
                 if run is not None and run.start_ns is not None
                 else self.get_clock().now().nanoseconds)
        self._status_pub.publish(conversions.diagnostic_array(
            stamp, 'controller/status', values, level, message))


#: ControllerStatus fields whose change is published (``sample`` changes every sample).
_STATUS_KEYS = tuple(f.name for f in dataclasses.fields(ControllerStatus) if f.name != 'sample')


class _Run(PlanningSession):
    """One maneuver: the core session and the node's input bookkeeping."""

    def __init__(self, cfg, name: str):
        super().__init__(cfg, name)
        self.rate_hz = cfg.maneuver.sample_rate_hz
        self.start_ns = None
        self.arrived: dict = {}
        self.applied_windows: set = set()
        self.pending: dict = {}
        self.wait_until = 0
        self.tracker = StreamTracker(self.rate_hz)
        self.guard = SampleGuard([None, None, None])
        self.last_received = (-1, None)
        self.filled = 0
        self.plan_invalid = 0
        self.revisions = 0
        self.estimates_late = 0
        self.jumps: dict = {}
        self.jumps_at_start = 0
        self.final_published = 0
        # Lockstep: final_until goes out every half lead while the generator decides (at
        # least every sample), else every quarter of the look-ahead.
        self.final_step = max(1, self.lead // 2)
        self.arming_id = ''
        self.reason = None
        self.angle_start_rad = 0.0
        self.min_stamp = 0
        self.seen_after_arm = 0
        self.start_deadline = 0
        self.bad_messages = 0

    def inputs(self) -> dict:
        """Counters of the bad input seen in this maneuver (and clock jumps back)."""
        counts = dict(self.tracker.counts)
        counts.update({'rejected_' + k: v for k, v in self.guard.counts.items()})
        counts['filled'] = self.filled
        counts['bad_messages'] = self.bad_messages
        counts['estimates_late'] = self.estimates_late
        counts['time_jumps_backward'] = (self.jumps.get('time_jumps_backward', 0)
                                         - self.jumps_at_start)
        return counts

    def plan_counts(self) -> dict:
        """Revisions published, plans made and plans the driver would have refused."""
        return {'revisions': self.revisions, 'plans_made': self.planner.plans_made,
                'plan_invalid': self.plan_invalid}

    def status(self):
        counts = dict(self.inputs(), plan_invalid=self.plan_invalid)
        return super().status(tuple(flag for flag, keys in _INPUT_FLAGS
                                    if any(counts.get(key) for key in keys)))


#: Status flags raised by the input counters of :meth:`_Run.inputs`.
_INPUT_FLAGS = (('measurements_missing', ('missing',)),
                ('measurements_rejected', ('rejected_non_finite', 'rejected_spike')),
                ('measurements_stale', ('stale',)),
                ('measurements_refused', ('future', 'jumps', 'bad_messages')),
                ('rate_mismatch', ('rate_mismatch',)),
                ('time_jump_backward', ('time_jumps_backward',)),
                ('plan_invalid', ('plan_invalid',)))


def _check_against_driver(cfg, angle_start_rad: float, limits: dict) -> str | None:
    """Why this maneuver must not run on a driver with these hard limits (None: it may)."""
    allowable = cfg.controller.allowable_root_moment_n_m
    if allowable > limits['root_moment_max_n_m']:
        return (f'controller.allowable_root_moment_n_m = {allowable!r} is above the rig\'s '
                f'root_moment_max_n_m = {limits["root_moment_max_n_m"]!r}; allowed range '
                f'(0, {limits["root_moment_max_n_m"]!r}]')
    target = angle_start_rad + cfg.maneuver.slew_angle_rad
    low, high = limits['hub_angle_min_rad'], limits['hub_angle_max_rad']
    if not low <= target <= high:
        return (f'maneuver.slew_angle_deg = {cfg.maneuver.slew_angle_deg!r} from the hub at '
                f'{angle_start_rad:.4f} rad ends at {target:.4f} rad, outside the driver\'s '
                f'hub angle envelope [{low:g}, {high:g}] rad')
    return None


def _run_config(cfg) -> dict:
    """The values a maneuver ran with (fixed at its start), for the record."""
    return {'slew_angle_deg': cfg.maneuver.slew_angle_deg,
            'residual_window_s': cfg.maneuver.residual_window_s,
            'controller': dataclasses.asdict(cfg.controller),
            'estimator': dataclasses.asdict(cfg.estimator)}


def _measurement(values: tuple) -> Measurement:
    angle, rate, moment = values
    return Measurement(gauge_v=NAN_ARRAY, root_moment_n_m=np.array([moment]),
                       hub_angle_rad=np.array([angle]), hub_rate_rad_s=np.array([rate]))


main = main_for(AdlControllerNode)

if __name__ == '__main__':
    main()
