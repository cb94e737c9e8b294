"""``sensor_publisher``: raw DAQ readings -> calibrated moment, hub angle and hub rate.

The core ``SensorProcessor`` (calibration and the Savitzky-Golay rate differentiator) on each
``daq/raw`` sample, published on ``sensors/joint_states`` with the sample's own stamp. The
processor needs consecutive samples; a gap in the stamps is reported (it would make the rate
wrong for one window) and a repeated or older stamp is dropped.
"""
from __future__ import annotations

from sensor_msgs.msg import JointState

from adl_slew.core.sensors import SensorProcessor

from . import contract, conversions
from .base import TestbedNode, main_for


class SensorPublisher(TestbedNode):
    """Calibration of the DAQ stream; see the module docstring."""

    node_name = contract.SENSORS
    groups = ('sensors', 'maneuver')

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.processor = SensorProcessor(self.cfg.sensors, self.cfg.maneuver.dt_s)
        self._dt_ns = conversions.NS_PER_S / self.cfg.maneuver.sample_rate_hz
        self._last_ns = None
        self._pub = self.contract_publisher(contract.MEASUREMENT, JointState)
        self.contract_subscription(contract.DAQ_RAW, JointState, self._on_raw, raw=True)

    def _on_raw(self, data: bytes) -> None:
        try:
            stamp, counts, volts = conversions.read_daq_raw_cdr(data)
        except ValueError as exc:
            self.get_logger().error(f'bad DAQ sample: {exc}', throttle_duration_sec=1.0)
            return
        if self._last_ns is not None:
            if stamp <= self._last_ns:
                self.get_logger().warning('repeated or older DAQ sample dropped',
                                          throttle_duration_sec=1.0)
                return
            if stamp - self._last_ns > 1.5 * self._dt_ns:
                self.get_logger().warning(
                    f'DAQ samples missing before t = {stamp / 1e9:.6f} s; the hub rate is '
                    'off for one filter window', throttle_duration_sec=1.0)
        self._last_ns = stamp
        try:
            meas = self.processor.process([conversions.adc_code(volts, self.cfg.sensors)],
                                          [counts])
        except ValueError as exc:
            self.get_logger().error(f'bad DAQ sample: {exc}', throttle_duration_sec=1.0)
            return
        self._pub.publish(conversions.joint_state_values_cdr(
            stamp, float(meas.hub_angle_rad[0]), float(meas.hub_rate_rad_s[0]),
            float(meas.root_moment_n_m[0])))


main = main_for(SensorPublisher)

if __name__ == '__main__':
    main()
