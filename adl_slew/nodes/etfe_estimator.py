"""``etfe_estimator``: the frequency estimator of the ADL method (Sec. II.C, steps 1-3).

Buffers the applied torque (as the driver reports it, ``effort[0]`` of
``sensors/joint_states``) and the measured root moment from the maneuver start (the first
sample with a non-zero torque, at or after the sample 0 the controller announces in
``controller/status``: a maneuver started on the samples of an aborted one still in flight
is started again from there), finds t* with the core ``TStarDetector``, and runs the selected
core estimator (``estimator.name``) on the window up to and including t*, and again on the
grown windows ``estimator.refine_delay_s`` (and ``refine_late_delay_s``) later, the windows
of ``adl_slew.core.params.estimation_window_ends`` that the offline simulation uses. Each
result goes out on ``estimate`` (latched): omega_1, omega_2, the static gain, t*, DL by eq (11)
and the window; a failure goes out as an ERROR status with the core's message, so the
controller need not wait for it. The estimator's own diagnostics (for ETFE the spectrum) go to
``estimate/diagnostics``.

The node listens to the 1 kHz streams only while it needs them: once the last window is
done it unsubscribes (each subscriber costs every 1 kHz publisher CPU, and this machine has
two cores for the whole graph), and subscribes again when the controller reports the
maneuver done (``controller/status``). A maneuver also ends when the torque has been zero for
``maneuver.residual_window_s``; the next non-zero torque starts the next one.

Bad input (counted in ``diagnostics``): a message that cannot be read (or a controller
status that is not one) is ignored; so is a status that ends a maneuver (idle, done,
aborted, refused) stamped at or before the sample 0 of the one under way (``stale_status``:
the status and the measurements are separate topics, in no order with each other);
measurements are checked as by ``sensor_publisher`` (stale, from the future, older or
repeated, rate mismatch, gaps, stamps on another clock; non-finite moments and spikes are
replaced by the last accepted value); a gap in the moment or torque buffer is filled, by
linear interpolation between its neighbours (moment) or by holding the last torque, so that
the windows stay on the sample grid. A gap longer than
``max_gap_s`` is not filled: the maneuver under way is given up (``maneuvers_given_up``),
each of its windows not yet estimated goes out as a failure (so the controller need not
wait for it), and the samples until the torque has been zero for
``maneuver.residual_window_s`` are ignored. So is a maneuver longer than
``MAX_MANEUVER_S``: the buffers never hold more than that. ``fault_publish_delay_s`` holds
every result back for that long (wall clock) before publishing it: fault injection, for the
late-estimate case.
"""
from __future__ import annotations

import collections
import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import JointState

from adl_slew import contract
from adl_slew.core.guards import SampleGuard, interpolate
from adl_slew.core.maneuver import MAX_MANEUVER_S, EstimationSchedule
from adl_slew.core.plant import modal_model

from . import conversions
from .base import (INPUT_PARAMETERS, REALTIME_PARAMETERS, STEADY, TestbedNode, input_tracker,
                   main_for, range_parameter, watch_time_jumps)


#: Samples kept to restart a maneuver from its announced start [samples].
RECENT_SAMPLES = 2000
#: Controller states that end a maneuver (or say none is under way).
ENDING_STATES = ('done', 'idle', 'aborted', 'refused')


class EtfeEstimator(TestbedNode):
    """Frequency estimation on the t* window; see the module docstring."""

    node_name = contract.ESTIMATOR
    groups = ('plant', 'sensors', 'maneuver', 'controller', 'estimator')
    own_parameters = INPUT_PARAMETERS + (
        range_parameter('fault_publish_delay_s', 0.0, 'Fault injection: every estimate is '
                        'published this long (wall clock) after it was computed [s]', 0.0,
                        3600.0),
    ) + REALTIME_PARAMETERS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        modal_model(self.cfg.plant)  # computed once now rather than at the first t*
        self.node_status = {'sample_rate_hz': self.cfg.maneuver.sample_rate_hz,
                            'input torque_non_finite': 0, 'bad_messages': 0,
                            'maneuvers_given_up': 0, 'stale_status': 0}
        self._warm_up()
        self._jumps = watch_time_jumps(self, self.node_status)
        self._estimate_pub = self.contract_publisher(contract.ESTIMATE, DiagnosticArray)
        self._diagnostics_pub = self.contract_publisher(contract.ESTIMATE_DIAGNOSTICS,
                                                        DiagnosticArray)
        self.contract_subscription(contract.STATUS, DiagnosticArray, self._on_status)
        self._streams: list = []
        self._disarm_due = False
        # The maneuver's sample 0 as the controller announces it (None: not known yet), and
        # the last samples taken in, from which a start on the wrong samples is mended.
        self._announced = None
        self._await_announcement = False
        self._recent = collections.deque(maxlen=RECENT_SAMPLES)
        self._reset()
        self._arm()
        self.create_timer(0.05, self._disarm_if_due, clock=STEADY)

    def _warm_up(self) -> None:
        """The estimator run once on the model's own maneuver, before any subscription, so
        that the first maneuver's estimates come as soon as the later ones' (cold, the t*
        window took 22-53 ms against the 15 ms of ``controller.estimate_latency_s``; see
        :func:`~adl_slew.core.simulate.warm_up_estimator`). ``warm_up_s`` in diagnostics."""
        from adl_slew.core.simulate import warm_up_estimator

        try:
            self.node_status['warm_up_s'] = round(warm_up_estimator(self.cfg), 4)
        except ValueError as exc:
            # Not fatal: the first maneuver's estimates are then only slower.
            self.node_status['warm_up_s'] = f'failed: {exc}'
            self.log.warning(f'estimator warm-up failed: {exc}')

    # ------------------------------------------------------------------ subscriptions
    def _arm(self) -> None:
        if not self._streams:
            self.tracker = input_tracker(self, self.cfg.maneuver.sample_rate_hz)
            self.guard = SampleGuard([self.own('spike_limit_n_m')], self.own('spike_max_rejects'))
            self._streams = [
                (contract.MEASUREMENT, self.contract_subscription(
                    contract.MEASUREMENT, JointState, self._on_measurement, raw=True))]

    def _disarm_if_due(self) -> None:
        # Not from the subscriptions' own callbacks: destroy them from this timer. Real time
        # only: a lockstep plant does not wait for a new subscription to match before its
        # next maneuver's first sample, so the estimator would miss the start.
        if self._disarm_due and self.get_parameter('use_sim_time').value:
            self._disarm_due = False
        if self._disarm_due:
            self._disarm_due = False
            for entry, sub in self._streams:
                self.drop_contract_subscription(entry, sub)
            self._streams = []
            self.log.info('windows done; not listening until the maneuver is over')

    def _on_status(self, msg: DiagnosticArray) -> None:
        try:
            values = conversions.diagnostic_values(msg)
        except ValueError as exc:
            self._bad_message(f'bad controller status ignored: {exc}')
            return
        state = values.get('state')
        if state in ENDING_STATES and self.start_ns is not None \
                and conversions.to_ns(msg.header.stamp) <= self.start_ns:
            # Sent before this maneuver's sample 0 (or at it: in lockstep the clock stands at
            # 0 until the first sample, and 'idle' is stamped 0 like sample 0), so about an
            # earlier one: the status and the measurements are separate topics, delivered in
            # no order with each other (a replay, a loaded machine), and a late 'idle' must
            # not restart the maneuver.
            self.node_status['stale_status'] += 1
            return
        if state in ENDING_STATES:
            # The maneuver is over (an aborted one too, whose torque may not have been zero
            # for a residual window before the next starts).
            self._reset()
            self._announced = None
            # A controller is there: the next maneuver starts where its status says.
            self._await_announcement = True
            self._arm()
            return
        start = values.get('maneuver_start_ns')
        if state in ('running', 'waiting_for_estimate') and start is not None \
                and start != self._announced:
            self._announced = start
            if self.start_ns != start:
                # Not started yet, or on samples of another maneuver (an aborted one's, still
                # in flight when it ended): start from the announced sample 0.
                if self.start_ns is not None:
                    self._reset()
                for sample in [r for r in self._recent if r[0] >= start]:
                    self._take(*sample)

    def _reset(self) -> None:
        self.start_ns = None
        self.cfg_run = self.cfg
        self.torque: list = []
        self.moment: list = []
        self.schedule = None
        self.zero_samples = 0
        #: A maneuver given up (long gap, too long): ignored until its torque is over.
        self._given_up = False

    # ------------------------------------------------------------------ buffers
    def _index(self, stamp_ns: int) -> int:
        return contract.sample_index(stamp_ns, self.start_ns,
                                     self.cfg_run.maneuver.sample_rate_hz)

    def _bad_message(self, text: str) -> None:
        self.node_status['bad_messages'] += 1
        self.log.error(text, throttle_duration_sec=1.0)

    def _on_measurement(self, data: bytes) -> None:
        try:
            stamp, _, _, moment, torque = conversions.read_joint_state_values_cdr(data)
        except ValueError as exc:
            self._bad_message(f'bad measurement ignored: {exc}')
            return
        missing = self.tracker.accept(stamp, self.get_clock().now().nanoseconds)
        if self.tracker.clock_offset_ns is not None:
            self.note_stream_clock(self.tracker, contract.MEASUREMENT.name)
        if missing is None:
            self._note()
            return
        if self.tracker.long_gap(missing):
            if self.start_ns is not None:
                self._give_up(f'{missing} samples missing before t = {stamp / 1e9:.6f} s '
                              f'(more than max_gap_s = {self.own("max_gap_s")} s)')
        (moment,), reason = self.guard.check((moment,), missing)
        if reason is not None:
            self._note()
        if not math.isfinite(torque):
            # The driver did not report the applied torque: hold the last one.
            self.node_status['input torque_non_finite'] += 1
            torque = self.torque[-1] if self.torque else 0.0
        self._recent.append((stamp, moment, torque))
        self._take(stamp, moment, torque)

    def _take(self, stamp: int, moment: float, torque: float) -> None:
        """Add one checked sample to the maneuver (starting one on a non-zero torque at or
        after the announced start)."""
        if self._given_up:
            self.zero_samples = self.zero_samples + 1 if torque == 0.0 else 0
            if self.zero_samples >= self._residual_samples():
                self._given_up = False
                self.zero_samples = 0
            return
        if self.start_ns is None:
            if torque == 0.0 or (self._await_announcement and self._announced is None) or (
                    self._announced is not None and stamp < self._announced):
                return
            self._reset()
            self.start_ns = stamp
            self.cfg_run = self.cfg
            self.schedule = EstimationSchedule(self.cfg_run)
            self.log.info(f'maneuver started at t = {stamp / 1e9:.6f} s')
        k = self._index(stamp)
        if k < len(self.moment):
            return  # repeated
        if self.tracker.long_gap(k - len(self.moment)) or k >= self._max_samples():
            self._give_up(f'sample {k} of the maneuver: a gap of {k - len(self.moment)} '
                          'samples or a maneuver longer than '
                          f'{MAX_MANEUVER_S:g} s')
            return
        if k > len(self.moment):
            # Samples lost: the moment filled between the neighbours, the torque held.
            gap = k - len(self.moment)
            last = self.moment[-1] if self.moment else moment
            filled = [v for (v,) in interpolate((last,), (moment,), gap)]
            self.node_status['filled'] = self.node_status.get('filled', 0) + gap
            self.torque.extend([self.torque[-1] if self.torque else torque] * gap)
            for value in filled:
                self._add_one(value)
            self._note()
        self.torque.append(torque)
        self._add_one(moment)
        if self.timing is not None and k % 10 == 0:
            # Benchmark timing: when every 10th sample was taken in (lag behind the driver).
            self.timing.setdefault('observed', []).append([self.start_ns, k,
                                                           time.monotonic_ns()])
        self.zero_samples = self.zero_samples + 1 if torque == 0.0 else 0
        self._run_due()
        if self.zero_samples >= self._residual_samples():
            self.log.info('maneuver over; waiting for the next one')
            self._reset()

    def _residual_samples(self) -> float:
        return self.cfg_run.maneuver.residual_window_s * self.cfg_run.maneuver.sample_rate_hz

    def _max_samples(self) -> int:
        return int(MAX_MANEUVER_S * self.cfg_run.maneuver.sample_rate_hz)

    def _give_up(self, reason: str) -> None:
        """Give up the maneuver under way: its windows not yet estimated go out as failures;
        the rest of it is ignored."""
        self.node_status['maneuvers_given_up'] += 1
        self.log.error(f'maneuver given up: {reason}')
        if self.schedule is not None:
            for done in self.schedule.fail_remaining(f'not estimated: {reason}'):
                self._publish_window(done)
            if self.schedule.k_star is not None:
                self._disarm_due = True
        self._reset()
        self._given_up = True

    def _note(self) -> None:
        self.node_status.update({'input ' + k: v for k, v in self.tracker.counts.items()})
        self.node_status.update({'rejected ' + k: v for k, v in self.guard.counts.items()})

    def _add_one(self, moment: float) -> None:
        self.moment.append(moment)
        if self.schedule.k_star is None:
            self.schedule.observe(np.array([moment]))
            if self.schedule.k_star is not None:
                dt = self.cfg_run.maneuver.dt_s
                self.log.info(f't* = {self.schedule.k_star * dt:.3f} s')

    # ------------------------------------------------------------------ estimation
    def _run_due(self) -> None:
        due = self.schedule.due if self.schedule is not None else []
        while due and len(self.torque) >= due[0] and len(self.moment) >= due[0]:
            self._run()
            if not due:
                self._disarm_due = True

    def _run(self) -> None:
        self._publish_window(self.schedule.run(self.cfg_run.estimator.name, self.torque,
                                               self.moment))

    def _publish_window(self, done) -> None:
        """Publish one window's estimate, or its failure (an ERROR status)."""
        cfg = self.cfg_run
        stamp = contract.sample_time_ns(self.start_ns, done.n_samples - 1,
                                        cfg.maneuver.sample_rate_hz)
        values, details = contract.estimate_message(self.start_ns, done, self.schedule.k_star,
                                                    cfg)
        if done.estimate is None:
            self.log.error(f'{done.window} estimate failed: {done.error}')
            self._publish(self._estimate_pub, conversions.diagnostic_array(
                stamp, 'estimate', values, DiagnosticStatus.ERROR, done.error))
            return
        result = done.estimate
        self._publish(self._estimate_pub, conversions.diagnostic_array(
            stamp, 'estimate', values, DiagnosticStatus.OK,
            f'{done.window}: omega_1 = {result.omega_1_rad_s:.4f} rad/s'))
        self._publish(self._diagnostics_pub, conversions.diagnostic_array(
            stamp, 'estimate/diagnostics', details, DiagnosticStatus.OK, done.window))
        self.log.info(f'{done.window} estimate over {done.n_samples} samples: '
                      f'omega_1 = {result.omega_1_rad_s:.4f} rad/s, omega_2 = '
                      f'{result.omega_2_rad_s:.4f} rad/s')

    def _publish(self, publisher, msg) -> None:
        """Publish now, or after ``fault_publish_delay_s`` (fault injection)."""
        delay = self.own('fault_publish_delay_s')
        if delay <= 0.0:
            publisher.publish(msg)
            return

        def fire() -> None:
            timer.cancel()
            self.destroy_timer(timer)
            publisher.publish(msg)
        timer = self.create_timer(delay, fire, clock=STEADY)
        self.node_status['delayed_publications'] = (
            self.node_status.get('delayed_publications', 0) + 1)


main = main_for(EtfeEstimator)

if __name__ == '__main__':
    main()
