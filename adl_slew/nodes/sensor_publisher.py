"""``sensor_publisher``: raw DAQ readings -> calibrated moment, hub angle and hub rate.

The core ``SensorProcessor`` (calibration and the Savitzky-Golay rate differentiator) on each
``daq/raw`` sample, published on ``sensors/joint_states`` with the sample's own stamp, with the
torque the driver reports it applied (``effort[0]``).

Bad input (counted in ``diagnostics``, warned about, throttled):

- a message that cannot be read, a repeated or older stamp (also after a time jump back),
  a stamp older than ``max_age_s`` or more than ``max_future_s`` ahead against this node's
  clock is ignored; stamps on another clock altogether (decades away: a node without
  ``use_sim_time`` in a lockstep graph, or the reverse) are warned about once, naming it;
- a stamp spacing that is not a whole number of this node's sample periods is a sample-rate
  mismatch with the DAQ (``rate_mismatch``);
- missing samples (a gap in the stamps) are counted; the processor gets them interpolated
  between the neighbours, so that the rate differentiator keeps its window, but only real
  samples are published (the consumers see the gap and count it too); a gap longer than
  ``max_gap_s`` is not filled: the differentiator and the spike guard start afresh after
  it (``long_gaps``), as at the start of a stream;
- a non-finite gauge reading, or one that jumps from the last accepted one by more than
  ``spike_limit_n_m`` (of moment), is replaced by the last accepted reading (sample and hold)
  and counted, so neither reaches a command; after ``spike_max_rejects`` jumps in a row the
  new level is accepted;
- a gauge reading that repeats the same ADC code ``stuck_samples`` times in a row although the
  gauge noise spans at least one LSB (a frozen DAQ channel: with the noise of table1.yaml,
  ~13 LSB, a repeat has a probability of ~3 %) is counted (``frozen``) and warned about; the
  reading is still used (nothing better is known), and the count shows in the recording.

The ``fault_*`` parameters (as ``plant_sim``'s) inject faults into the published moment,
for testing the consumers; a drop rate is refused under ``use_sim_time`` (lockstep).
"""
from __future__ import annotations

from sensor_msgs.msg import JointState

from adl_slew import contract
from adl_slew.core.injection import DROP, FaultInjector
from adl_slew.core.guards import SampleGuard, interpolate
from adl_slew.core.sensors import SensorProcessor, adc_code

from . import conversions
from .base import (FAULT_PARAMETERS, INPUT_PARAMETERS, REALTIME_PARAMETERS, TestbedNode,
                   fault_params, input_tracker, main_for, watch_time_jumps)


class SensorPublisher(TestbedNode):
    """Calibration of the DAQ stream; see the module docstring."""

    node_name = contract.SENSORS
    groups = ('sensors', 'maneuver')
    own_parameters = INPUT_PARAMETERS + FAULT_PARAMETERS + REALTIME_PARAMETERS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        sensors = self.cfg.sensors
        self.processor = SensorProcessor(sensors, self.cfg.maneuver.dt_s)
        rate = self.cfg.maneuver.sample_rate_hz
        self.tracker = input_tracker(self, rate)
        self._spike_v = self.own('spike_limit_n_m') * sensors.gauge_gain_v_per_n_m
        self.guard = SampleGuard([self._spike_v], self.own('spike_max_rejects'))
        faults = fault_params(self, self.get_parameter('use_sim_time').value)
        self.injector = (FaultInjector(faults, self.cfg.maneuver.dt_s) if faults.active
                         else None)
        self._last_raw = None
        lsb_v = (sensors.adc_max_v - sensors.adc_min_v) / 2 ** sensors.adc_bits
        self._stuck_limit = self.own('stuck_samples') if sensors.gauge_noise_v >= lsb_v else 0
        self._repeats = 0
        self.frozen = {'events': 0, 'samples': 0}
        self.bad_messages = 0
        self.published = 0
        self.node_status = {'sample_rate_hz': rate}
        self._jumps = watch_time_jumps(self, self.node_status)
        self._note()
        self._pub = self.contract_publisher(contract.MEASUREMENT, JointState)
        self.contract_subscription(contract.DAQ_RAW, JointState, self._on_raw, raw=True)

    def _note(self) -> None:
        """Counters into the diagnostics (published when they change, at most at 20 Hz)."""
        status = self.node_status
        status.update({'input ' + k: v for k, v in self.tracker.counts.items()})
        if self.tracker.max_lead_ns is not None:
            # What max_future_s must stay above (the largest lead over this node's clock).
            status['input max_lead_s'] = round(self.tracker.max_lead_ns / 1e9, 3)
        status.update({'rejected ' + k: v for k, v in self.guard.counts.items()})
        status['bad_messages'] = self.bad_messages
        status['frozen'] = dict(self.frozen)
        status['published'] = self.published
        if self.injector is not None:
            status['injected'] = dict(self.injector.counts)

    def _on_raw(self, data: bytes) -> None:
        log = self.log
        try:
            stamp, counts, volts, torque = conversions.read_daq_raw_cdr(data)
        except ValueError as exc:
            self.bad_messages += 1
            self._note()
            log.error(f'bad DAQ sample ignored: {exc}', throttle_duration_sec=1.0)
            return
        before = dict(self.tracker.counts)
        missing = self.tracker.accept(stamp, self.get_clock().now().nanoseconds)
        if self.tracker.clock_offset_ns is not None:
            self.note_stream_clock(self.tracker, contract.DAQ_RAW.name)
        if missing is None or missing > 0 or self.tracker.counts != before:
            self._warn(stamp, missing, before)
        if missing is None:
            self._note()
            return
        if self.tracker.long_gap(missing):
            # Too long to fill: the stream starts afresh here, as at its first sample.
            self.processor.reset()
            guard = SampleGuard([self._spike_v], self.guard.max_rejects)
            guard.counts = self.guard.counts
            self.guard = guard
            self._last_raw = None
            self._repeats = 0
            missing = 0
        (volts,), reason = self.guard.check((volts,), missing)
        if reason is not None:
            log.warning(f'DAQ gauge reading at t = {stamp / 1e9:.6f} s rejected ({reason}); '
                        'holding the last accepted one', throttle_duration_sec=1.0)
        code = adc_code(volts, self.cfg.sensors)
        raw = (float(code), float(counts))
        self._check_stuck(stamp, raw)
        block = ([] if not missing or self._last_raw is None
                 else interpolate(self._last_raw, raw, missing)) + [raw]
        self._last_raw = raw
        try:
            for c, n in block:
                _, moment, angle, rate = self.processor.process_one(int(round(c)),
                                                                    int(round(n)))
        except ValueError as exc:
            self.bad_messages += 1
            self._note()
            log.error(f'bad DAQ sample: {exc}', throttle_duration_sec=1.0)
            return
        if self.injector is not None:
            what, moment = self.injector.sample(moment)
            if what == DROP:
                self._note()
                return
        self._pub.publish(contract.joint_state_values_cdr(stamp, angle, rate, moment, torque))
        self.published += 1
        self._note()

    def _check_stuck(self, stamp: int, raw: tuple) -> None:
        if not self._stuck_limit:
            return
        same = self._last_raw is not None and raw[0] == self._last_raw[0]
        self._repeats = self._repeats + 1 if same else 0
        if self._repeats == self._stuck_limit - 1:
            self.frozen['events'] += 1
            self.log.warning(f'gauge reading frozen at t = {stamp / 1e9:.6f} s '
                             f'({self._stuck_limit} equal ADC codes in a row)',
                             throttle_duration_sec=1.0)
        if self._repeats >= self._stuck_limit - 1:
            self.frozen['samples'] += 1

    def _warn(self, stamp: int, missing, before: dict) -> None:
        counts = self.tracker.counts
        what = [k for k in counts if counts[k] != before[k] and k != 'missing']
        self.log.warning(
            f'DAQ sample at t = {stamp / 1e9:.6f} s: {", ".join(what) or "gap"}'
            + ('; ignored' if missing is None else f'; {missing} sample(s) missing before it'),
            throttle_duration_sec=1.0)


main = main_for(SensorPublisher)

if __name__ == '__main__':
    main()
