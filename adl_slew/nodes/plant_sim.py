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
    arrived for ``command_timeout_s`` (the watchdog; it releases when commands come back
    and counts its trips, ``watchdog_trips`` in ``diagnostics``). Samples missed by a late
    timer are caught up at once, so the sample clock never drifts from the wall clock.

Fault injection (``fault_*`` parameters, :class:`adl_slew.core.faults.FaultInjector`, seeded):
from the first torque command on, each DAQ reading may be dropped (real time only: in
lockstep a lost sample would stall the loop, so a drop rate is refused there), its gauge
voltage replaced by NaN, given a spike or extra noise, or frozen for a while; the counts go
to ``diagnostics`` (``injected``).
"""
from __future__ import annotations

import math
import time

import numpy as np
from geometry_msgs.msg import WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState

from adl_slew import contract
from adl_slew.core.injection import DROP, FaultInjector
from adl_slew.core.plant import Plant
from adl_slew.core.sensors import Daq

from . import conversions, ros_qos
from .base import (FAULT_PARAMETERS, MODES, STEADY, TestbedNode, choice_parameter, fault_params,
                   main_for, range_parameter)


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
        range_parameter('command_timeout_s', 0.008,
                        'Real-time mode: the torque is zeroed when no command has '
                        'arrived for this long (watchdog; 8 ms + the 1 ms sample meets the '
                        '10 ms goal) [s]', 0.0, 10.0,
                        low_open=True, read_only=False),
        range_parameter('clock_period_s', 0.01,
                        'Lockstep mode: /clock is published every this long of '
                        'simulation time, rounded to whole samples (at least one) [s]',
                        0.0, 1.0),
    ) + FAULT_PARAMETERS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.cfg
        self.lockstep = self.own('mode') == 'lockstep'
        self.rate_hz = cfg.maneuver.sample_rate_hz
        self.dt_ns = contract.NS_PER_S / self.rate_hz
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
        faults = fault_params(self, self.lockstep)
        self._injector = FaultInjector(faults, cfg.maneuver.dt_s) if faults.active else None
        self._commanded = False
        # Benchmark timing (TestbedNode.timing, on with ADL_SLEW_TIMING_DIR): the steady time
        # [ns] each DAQ sample k was published (index k) and (stamp, steady arrival time) of
        # each command, from which `adl-slew bench` computes the sample-to-command latency.
        self._sample_steady_ns = self._command_arrivals = None
        if self.timing is not None:
            self._sample_steady_ns, self._command_arrivals = [], []
            self.timing.update({'mode': self.own('mode'), 'sample_rate_hz': self.rate_hz,
                                'start_ns': self.start_ns,
                                'sample_steady_ns': self._sample_steady_ns,
                                'commands_stamp_steady_ns': self._command_arrivals})

        self._raw_pub = self.contract_publisher(contract.DAQ_RAW, JointState)
        self._truth_pub = self.contract_publisher(contract.GROUND_TRUTH, JointState)
        self.contract_subscription(contract.TORQUE_COMMAND, WrenchStamped, self._on_command,
                                   raw=True)
        if self.lockstep:
            self._clock_pub = self.create_publisher(Clock, contract.CLOCK_TOPIC.name,
                                                    ros_qos.CLOCK)
            self._publish_clock()
            # While idle (no command), repeat the clock so that late joiners get the time.
            self.create_timer(0.2, self._idle_clock, clock=STEADY)
        else:
            self._t0_steady_ns = None
            self.create_timer(1.0 / self.rate_hz, self._tick, clock=STEADY)
        self.node_status = {'mode': self.own('mode'), 'watchdog_tripped': False,
                            'watchdog_trips': 0, 'sample_rate_hz': self.rate_hz,
                            'commands_rejected': 0}
        if self._injector is not None:
            self.node_status['injected'] = dict(self._injector.counts)
        self.get_logger().info(
            f'{self.own("mode")} plant at {self.rate_hz:g} Hz, EI = '
            f'{cfg.plant.flexural_rigidity_n_m2!r} N m^2, seed {self.own("seed")}')

    # ------------------------------------------------------------------ sample stepping
    def _stamp(self, k: int) -> int:
        return contract.sample_time_ns(self.start_ns, k, self.rate_hz)

    def _publish_raw(self) -> None:
        """The DAQ reading of the current sample (draws its gauge noise: once per sample)."""
        out = self._current
        raw = self.daq.sample(np.array([out.root_moment_n_m]), np.array([out.hub_angle_rad]))
        if self._sample_steady_ns is not None:
            self._sample_steady_ns.append(time.monotonic_ns())
        self._raw_sent = True
        gauge_v = float(raw.gauge_v[0])
        if self._injector is not None and self._commanded:
            gain = self.cfg.sensors.gauge_gain_v_per_n_m
            what, moment = self._injector.sample(gauge_v / gain)
            self.node_status['injected'] = dict(self._injector.counts)
            if what == DROP:
                return
            gauge_v = moment * gain
        self._raw_pub.publish(contract.daq_raw_cdr(
            self._stamp(self.k), int(raw.encoder_counts[0]), gauge_v))

    def _step(self, torque_n_m: float) -> bytes:
        """Apply ``torque_n_m`` over the current sample and move to the next one.

        Returns the ground truth of the sample just applied (CDR) for the caller to publish:
        in lockstep after the next DAQ sample, off the loop's critical path.
        """
        if not self._raw_sent:
            self._publish_raw()
        applied = self.plant.saturate(torque_n_m)
        out = self._current
        truth = contract.joint_state_values_cdr(
            self._stamp(self.k), float(out.hub_angle_rad), float(out.hub_rate_rad_s),
            float(out.root_moment_n_m), applied)
        self.plant.advance(applied, 1)
        self.k += 1
        self._current = self.plant.outputs(self.plant.state)
        self._raw_sent = False
        self._stepped = True
        return truth

    # ------------------------------------------------------------------ lockstep
    def _on_command(self, data: bytes) -> None:
        stamp, torque = conversions.read_command_cdr(data)
        if self._command_arrivals is not None:
            self._command_arrivals.append((stamp, time.monotonic_ns()))
        if not math.isfinite(torque):
            self.node_status['commands_rejected'] += 1
            self.get_logger().error(f'non-finite torque command {torque!r} ignored',
                                    throttle_duration_sec=1.0)
            return
        self._commanded = True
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
        truth = self._step(torque)
        if self.k % self._clock_every == 0:
            self._publish_clock()
        self._publish_raw()
        self._truth_pub.publish(truth)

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
            if self.timing is not None:
                self.timing['start_ns'] = self.start_ns
        due = int((now - self._t0_steady_ns) // self.dt_ns) + 1 - self.k
        for _ in range(max(0, due)):
            self._truth_pub.publish(self._step(self._watched_torque(now)))

    def _watched_torque(self, now_ns: int) -> float:
        last = self._last_command_steady_ns
        timeout_ns = self.own('command_timeout_s') * contract.NS_PER_S
        tripped = last is not None and now_ns - last > timeout_ns
        if tripped != self._watchdog_tripped:
            self._watchdog_tripped = tripped
            self.node_status['watchdog_tripped'] = tripped
            if tripped:
                self.node_status['watchdog_trips'] += 1
                self.get_logger().warning(
                    f'no torque command for {self.own("command_timeout_s")} s: torque zeroed')
        return 0.0 if tripped or last is None else self._held_n_m


main = main_for(PlantSim)

if __name__ == '__main__':
    main()
