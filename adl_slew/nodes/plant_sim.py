"""``plant_sim``: hub + beam at the sample rate (core ``Plant`` + ``Daq``), a DAQ stand-in.

Publishes what a DAQ driver would (``daq/raw``: encoder counts and bridge voltage), so that a
lab replaces this node by its driver; takes ``torque_command``; publishes the ground truth
(true angle, rate, root moment and applied torque) on ``ground_truth/joint_states``.

Time (parameter ``mode``):

``lockstep``
    The plant owns ``/clock``: it advances from sample k to k + 1 only when the command for
    sample k has arrived. On that command it publishes the ground truth of sample k, advances,
    and publishes the DAQ reading of sample k + 1 (and the clock, every ``clock_period_s``:
    each /clock message wakes every node, and the stamps, not the node clocks, carry the
    sample time); the reading of sample 0 goes out with the first command. A command
    therefore depends on readings up to the previous sample (one sample of computation
    delay, as offline), two samples are in flight, and the run is deterministic for a seed
    and as fast as the graph allows. Time stands still without commands, so there is no
    watchdog; while idle the clock is repeated for late joiners.
``realtime``
    A steady 1 kHz timer; each sample the plant publishes the reading, applies the latest
    command (holding it if the next one is late), and zeroes the torque when no command has
    arrived for ``command_timeout_s`` (the watchdog). Samples missed by a late timer are
    caught up at once, so the sample clock never drifts from the wall clock.
"""
from __future__ import annotations

import math

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from adl_slew.core.plant import Plant
from adl_slew.core.sensors import Daq

from . import contract, conversions
from .base import STEADY, TestbedNode, choice_parameter, main_for, range_parameter

MODES = ('lockstep', 'realtime')


class PlantSim(TestbedNode):
    """The simulated plant and DAQ; see the module docstring."""

    node_name = contract.PLANT
    groups = ('plant', 'sensors', 'maneuver')
    own_parameters = (
        choice_parameter('mode', 'lockstep',
                         'lockstep: advance one sample per command and publish /clock '
                         '(simulation time); realtime: run at the wall-clock rate '
                         'holding the last command', MODES),
        range_parameter('seed', 0, 'Seed of the gauge noise [-]', 0, 2 ** 63 - 1),
        range_parameter('command_timeout_s', 0.1,
                        'Real-time mode: the torque is zeroed when no command has '
                        'arrived for this long (watchdog) [s]', 0.0, 10.0,
                        low_open=True, read_only=False),
        range_parameter('clock_period_s', 0.01,
                        'Lockstep mode: /clock is published every this long of '
                        'simulation time, rounded to whole samples (at least one) [s]',
                        0.0, 1.0),
    )

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.cfg
        self.lockstep = self.own('mode') == 'lockstep'
        self.rate_hz = cfg.maneuver.sample_rate_hz
        self.dt_ns = conversions.NS_PER_S / self.rate_hz
        self.plant = Plant(cfg.plant, cfg.maneuver.dt_s)
        self.daq = Daq(cfg.sensors, self.own('seed'))
        self.k = 0
        self.start_ns = 0 if self.lockstep else None
        self._raw_sent = False
        self._current = self.plant.outputs(self.plant.state)
        self._held_n_m = 0.0
        self._last_command_steady_ns = None
        self._watchdog_tripped = False
        self._clock_every = max(1, int(round(self.own('clock_period_s') * self.rate_hz)))
        self._stepped = False

        self._raw_pub = self.contract_publisher(contract.DAQ_RAW, JointState)
        self._truth_pub = self.contract_publisher(contract.GROUND_TRUTH, JointState)
        self.contract_subscription(contract.TORQUE_COMMAND, WrenchStamped, self._on_command,
                                   raw=True)
        if self.lockstep:
            self._clock_pub = self.create_publisher(Clock, contract.CLOCK_TOPIC.name,
                                                    contract.CLOCK)
            self._publish_clock()
            # While idle (no command), repeat the clock so that late joiners get the time.
            self.create_timer(0.2, self._idle_clock, clock=STEADY)
        else:
            self._t0_steady_ns = None
            self.create_timer(1.0 / self.rate_hz, self._tick, clock=STEADY)
        self.node_status = {'mode': self.own('mode'), 'watchdog_tripped': False}
        self.get_logger().info(
            f'{self.own("mode")} plant at {self.rate_hz:g} Hz, EI = '
            f'{cfg.plant.flexural_rigidity_n_m2!r} N m^2, seed {self.own("seed")}')

    # ------------------------------------------------------------------ sample stepping
    def _stamp(self, k: int) -> int:
        return conversions.sample_time_ns(self.start_ns, k, self.rate_hz)

    def _publish_raw(self) -> None:
        """The DAQ reading of the current sample (draws its gauge noise: once per sample)."""
        out = self._current
        raw = self.daq.sample(np.array([out.root_moment_n_m]), np.array([out.hub_angle_rad]))
        self._raw_pub.publish(conversions.daq_raw_cdr(
            self._stamp(self.k), int(raw.encoder_counts[0]), float(raw.gauge_v[0])))
        self._raw_sent = True

    def _step(self, torque_n_m: float) -> None:
        """Apply ``torque_n_m`` over the current sample and move to the next one."""
        if not self._raw_sent:
            self._publish_raw()
        applied = self.plant.saturate(torque_n_m)
        out = self._current
        self._truth_pub.publish(conversions.joint_state_values_cdr(
            self._stamp(self.k), float(out.hub_angle_rad), float(out.hub_rate_rad_s),
            float(out.root_moment_n_m), applied))
        self.plant.advance(applied, 1)
        self.k += 1
        self._current = self.plant.outputs(self.plant.state)
        self._raw_sent = False
        self._stepped = True

    # ------------------------------------------------------------------ lockstep
    def _on_command(self, data: bytes) -> None:
        stamp, torque = conversions.read_command_cdr(data)
        if not math.isfinite(torque):
            self.get_logger().error(f'non-finite torque command {torque!r} ignored',
                                    throttle_duration_sec=1.0)
            return
        if not self.lockstep:
            self._last_command_steady_ns = STEADY.now().nanoseconds
            self._held_n_m = torque
            return
        due = self._stamp(self.k)
        if stamp < due - self.dt_ns / 2:
            self.get_logger().warning(
                f'stale command for t = {stamp / 1e9:.6f} s ignored (plant at '
                f'{due / 1e9:.6f} s)', throttle_duration_sec=1.0)
            return
        self._step(torque)
        if self.k % self._clock_every == 0:
            self._publish_clock()
        self._publish_raw()

    def _publish_clock(self) -> None:
        self._clock_pub.publish(Clock(clock=conversions.to_time(self._stamp(self.k))))

    def _idle_clock(self) -> None:
        if not self._stepped:
            self._publish_clock()
        self._stepped = False

    # ------------------------------------------------------------------ real time
    def _tick(self) -> None:
        now = STEADY.now().nanoseconds
        if self._t0_steady_ns is None:
            self._t0_steady_ns = now
            self.start_ns = self.get_clock().now().nanoseconds
        due = int((now - self._t0_steady_ns) // self.dt_ns) + 1 - self.k
        for _ in range(max(0, due)):
            self._step(self._watched_torque(now))

    def _watched_torque(self, now_ns: int) -> float:
        last = self._last_command_steady_ns
        timeout_ns = self.own('command_timeout_s') * conversions.NS_PER_S
        tripped = last is not None and now_ns - last > timeout_ns
        if tripped != self._watchdog_tripped:
            self._watchdog_tripped = tripped
            self.node_status['watchdog_tripped'] = tripped
            if tripped:
                self.get_logger().warning(
                    f'no torque command for {self.own("command_timeout_s")} s: torque zeroed')
        return 0.0 if tripped or last is None else self._held_n_m


main = main_for(PlantSim)

if __name__ == '__main__':
    main()
