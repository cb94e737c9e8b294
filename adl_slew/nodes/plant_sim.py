"""``plant_sim``: hub + beam at the sample rate (core ``Plant`` + ``Daq``), the simulated driver.

Publishes what a DAQ driver would (``daq/raw``: encoder counts, bridge voltage and the torque
it applied), so that a lab replaces this node by its driver, and the ground truth (true angle,
rate, root moment and applied torque) on ``ground_truth/joint_states``. It executes
time-stamped torque plans (``torque_plan``, :mod:`adl_slew.core.plan`) on its own sample
clock: the torque of sample k is the plan's value at k. A revision that arrives after its
first sample applies from the next sample on, and its lateness is counted; a plan with a
non-finite torque, one above ``plant.max_torque_n_m`` or one that does not end at zero is
refused whole and named. Every revision is reported on ``driver/plan_events``; ``~/stop``
(``std_srvs/Trigger``) zeroes the torque at once and drops the plan. There is no command
watchdog: every plan is complete (it ends at zero torque with the hub at rest), so a
controller that dies leaves a plan that finishes the slew, and a stall of the controller or
of the transport cannot cut the torque mid-maneuver.

Time (parameter ``mode``):

``lockstep``
    The plant owns ``/clock`` and runs ahead as far as the plan is final
    (``torque_plan/final_until``, published by the controller, which keeps it within a
    quarter of the streams' history of what it has observed): up to there it executes the
    plan sample by sample as fast as the graph takes the samples, then waits. The run is
    deterministic for a seed and equals the offline simulation.
``realtime``
    The driver's sample clock is the steady clock from the first tick on: sample k is
    executed at t0 + k / rate, with the plan's torque for k as the plan stood at that tick
    (a revision applies from the sample after its arrival, whenever the node gets to it).
    The samples are published in packets every ``packet_period_s`` (each sample its own
    message with its own stamp), as a USB or EtherCAT DAQ delivers frames: one wake-up per
    packet instead of per sample in every process of the chain, which is what lets five
    Python processes keep up with 1 kHz on two cores. A packet late from its timer carries
    every sample due by then, so the clock never drifts from the wall clock.

Fault injection (``fault_*`` parameters, :class:`adl_slew.core.injection.FaultInjector`,
seeded): from the first non-zero torque on, each DAQ reading may be dropped (real time only:
in lockstep a lost sample would stall the loop, so a drop rate is refused there), its gauge
voltage replaced by NaN, given a spike or extra noise, or frozen for a while; the counts go to
``diagnostics`` (``injected``).
"""
from __future__ import annotations

import dataclasses
import json
import time

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from adl_slew import contract
from adl_slew.core.driver import EXECUTING, IDLE, ArmingGate, DriverLimits, PlanTape
from adl_slew.core.injection import DROP, FaultInjector
from adl_slew.core.plan import PlanExecutor
from adl_slew.core.plant import Plant
from adl_slew.core.sensors import Daq

from . import conversions, ros_qos
from .base import (FAULT_PARAMETERS, MODES, REALTIME_PARAMETERS, STEADY, TestbedNode,
                   bool_parameter, choice_parameter, fault_params, main_for, range_parameter)


class PlantSim(TestbedNode):
    """The simulated plant and DAQ; see the module docstring."""

    node_name = contract.PLANT
    groups = ('plant', 'sensors', 'maneuver')
    own_parameters = (
        choice_parameter('mode', 'lockstep',
                         'lockstep: run ahead as far as the plan is final and publish /clock '
                         '(simulation time); realtime: run at the wall-clock rate', MODES),
        range_parameter('seed', 0, 'Seed of the gauge noise [-]', 0, 2 ** 63 - 1),
        range_parameter('packet_period_s', 0.005,
                        'Real-time mode: the samples are published in packets, every this '
                        'long (rounded to whole samples, at least one); each sample keeps its '
                        'own message and stamp and is executed at its own tick, a plan '
                        'revision from the sample after its arrival [s]', 0.0, 0.05),
        range_parameter('timer_lead_s', 0.0005,
                        'Real-time mode: the packet timer is scheduled this long before the '
                        'ticks of the samples it publishes and waits in its callback for the '
                        'newest one, so that the executor\'s wake-up latency (0.2-0.4 ms '
                        'alone on this machine) does not make every packet late [s]',
                        0.0, 0.002),
        range_parameter('clock_period_s', 0.01,
                        'Lockstep mode: /clock is published every this long of '
                        'simulation time, rounded to whole samples (at least one) [s]',
                        0.0, 1.0),
        range_parameter('arm_timeout_s', 15.0,
                        'An arming that has had no plan for this long (steady clock) ends '
                        '(expired) [s]', 0.0, 60.0, low_open=True),
        bool_parameter('settle_on_arm', True,
                       'Simulation: at each arming the beam is put at rest where the hub '
                       'stands (on the encoder count it reads), and the gauge noise restarts '
                       'from the seed at the first sample of the arming\'s first plan, so '
                       'that every maneuver starts as the first one, in real time as in '
                       'lockstep (a real rig waits for the beam to settle) [-]'),
        range_parameter('hub_angle_min_rad', -6.283185307179586,
                        'Hard limit: the hub angle envelope\'s lower end; beyond it the torque '
                        'goes off, flagged [rad]', -1e4, 1e4),
        range_parameter('hub_angle_max_rad', 6.283185307179586,
                        'Hard limit: the hub angle envelope\'s upper end [rad]', -1e4, 1e4),
        range_parameter('hub_rate_max_rad_s', 2.0,
                        'Hard limit: a hub rate above this in magnitude turns the torque off, '
                        'flagged (the 60 deg bang-bang slew peaks at 1.0 rad/s) [rad/s]',
                        0.0, 1e3, low_open=True),
        range_parameter('root_moment_max_n_m', 0.01769,
                        "The structure's allowable root moment as the rig states it: a "
                        'controller whose allowable level is above it is refused at arming '
                        '[N m]', 0.0, 1e3, low_open=True),
    ) + FAULT_PARAMETERS + REALTIME_PARAMETERS

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        cfg = self.cfg
        self.lockstep = self.own('mode') == 'lockstep'
        self.rate_hz = cfg.maneuver.sample_rate_hz
        self.dt_ns = contract.NS_PER_S / self.rate_hz
        self.plant = Plant(cfg.plant, cfg.maneuver.dt_s)
        self.daq = self._seeded_daq()
        self.plans = PlanExecutor(cfg.plant.max_torque_n_m)
        self.limits = DriverLimits(cfg.plant.max_torque_n_m, self.own('hub_angle_min_rad'),
                                   self.own('hub_angle_max_rad'), self.own('hub_rate_max_rad_s'),
                                   self.own('root_moment_max_n_m'))
        self.gate = ArmingGate(self.own('arm_timeout_s'))
        self._plan_end = None     # sample from which the armed plan's torque is zero for good
        self.hard_limit = None    # the last hard-limit trip
        # The samples ahead are computed in blocks under the plan in force
        # (core.driver.PlanTape); a revision cuts the tape where it changes the plan.
        self.tape = PlanTape(self.plant, self.daq, self.plans)
        self.k = 0
        self.start_ns = 0 if self.lockstep else None
        self.final_k = 0
        self._clock_every = max(1, int(round(self.own('clock_period_s') * self.rate_hz)))
        self._stepped = False
        faults = fault_params(self, self.lockstep)
        self._injector = FaultInjector(faults, cfg.maneuver.dt_s) if faults.active else None
        self._moved = False
        # Whether a torque has been applied since the plant was last at rest from the start
        # or settled (settle_on_arm settles only then: a fresh plant is at rest already).
        self._disturbed = False
        # Benchmark timing (TestbedNode.timing, on with ADL_SLEW_TIMING_DIR): the steady time
        # [ns] each DAQ sample k was published (index k), against the sample clock's ticks.
        # Real time, per packet: its newest sample and the steady time the driver was ready
        # to publish it (after the timer's lead), against that sample's tick.
        self._sample_steady_ns = self._packet_newest = self._packet_ready_ns = None
        if self.timing is not None:
            self._sample_steady_ns, self._packet_newest, self._packet_ready_ns = [], [], []
            self.timing.update({'mode': self.own('mode'), 'sample_rate_hz': self.rate_hz,
                                'start_ns': self.start_ns,
                                'sample_steady_ns': self._sample_steady_ns,
                                'packet_newest': self._packet_newest,
                                'packet_ready_ns': self._packet_ready_ns})

        self._raw_pub = self.contract_publisher(contract.DAQ_RAW, JointState)
        self._truth_pub = self.contract_publisher(contract.GROUND_TRUTH, JointState)
        self._events_pub = self.contract_publisher(contract.PLAN_EVENTS, DiagnosticArray)
        self._state_pub = self.contract_publisher(contract.DRIVER_STATE, DiagnosticArray)
        self.contract_subscription(contract.TORQUE_PLAN, JointTrajectory, self._on_plan,
                                   raw=True)
        self.create_service(Trigger, contract.ARM_SERVICE, self._on_arm)
        self.create_service(Trigger, contract.STOP_SERVICE, self._on_stop)
        self.create_timer(0.1, self._check_expiry, clock=STEADY)
        self.node_status = {'mode': self.own('mode'), 'sample_rate_hz': self.rate_hz,
                            'plan': dict(self.plans.counts), 'driver': dict(self.gate.counts)}
        if self.lockstep:
            self.contract_subscription(contract.FINAL_UNTIL, Time, self._on_final_until,
                                       raw=True)
            self._clock_pub = self.create_publisher(Clock, contract.CLOCK_TOPIC.name,
                                                    ros_qos.CLOCK)
            self._publish_clock()
            # While idle, repeat the clock so that late joiners get the time; and go on
            # stepping towards the final sample in slices (the executor stays responsive).
            self.create_timer(0.2, self._idle_clock, clock=STEADY)
            self.create_timer(0.001, self._run_lockstep, clock=STEADY)
        else:
            self._t0_steady_ns = None
            packet = max(1, int(round(self.own('packet_period_s') * self.rate_hz)))
            self._packet_ns = int(round(packet * self.dt_ns))
            self._lead_ns = int(round(self.own('timer_lead_s') * contract.NS_PER_S))
            self._packet_timer = self.create_timer(packet / self.rate_hz, self._tick,
                                                   clock=STEADY)
        if self._injector is not None:
            self.node_status['injected'] = dict(self._injector.counts)
        self._publish_state()
        self.get_logger().info(
            f'{self.own("mode")} plant at {self.rate_hz:g} Hz, EI = '
            f'{cfg.plant.flexural_rigidity_n_m2!r} N m^2, seed {self.own("seed")}')

    # ------------------------------------------------------------------ sample stepping
    def _stamp(self, k: int) -> int:
        return contract.sample_time_ns(self.start_ns, k, self.rate_hz)

    def _step(self) -> None:
        """Publish the reading and the ground truth of the current sample (computed ahead by
        the tape under the plan in force) and move to the next one."""
        sample = self.tape.next()
        applied = sample.torque_n_m
        self._moved = self._moved or applied != 0.0
        self._disturbed = self._disturbed or applied != 0.0
        stamp = self._stamp(sample.k)
        if self._sample_steady_ns is not None:
            self._sample_steady_ns.append(time.monotonic_ns())
        gauge_v = sample.gauge_v
        drop = False
        if self._injector is not None and self._moved:
            gain = self.cfg.sensors.gauge_gain_v_per_n_m
            what, moment = self._injector.sample(gauge_v / gain)
            self.node_status['injected'] = dict(self._injector.counts)
            drop = what == DROP
            gauge_v = moment * gain
        if not drop:
            self._raw_pub.publish(contract.daq_raw_cdr(stamp, sample.encoder_counts, gauge_v,
                                                       applied))
        self._truth_pub.publish(contract.joint_state_values_cdr(
            stamp, sample.hub_angle_rad, sample.hub_rate_rad_s, sample.root_moment_n_m,
            applied))
        self.k = self.tape.k
        self._stepped = True
        if self.gate.state == EXECUTING:
            self._check_execution(sample)

    def _check_execution(self, sample) -> None:
        """The hard limits on the sample just executed, and the end of the armed plan."""
        broken = self.limits.violation(sample.hub_angle_rad, sample.hub_rate_rad_s)
        if broken is not None:
            # Torque off from the next sample, whatever the plan says.
            self.plans.stop(self.k)
            self.tape.revised(self.k)
            self.hard_limit = {'sample': sample.k, 'reason': broken}
            self.node_status['hard_limit'] = self.hard_limit
            self.gate.end('hard_limit')
            self._ended_at(self.k)
            self.log.error(f'hard limit at sample {sample.k}: {broken}; torque off')
            self._publish_state()
        elif self._plan_end is not None and self.k >= self._plan_end:
            # The plan's torque is zero from here on for good: the maneuver is over for the
            # driver, and nothing more is taken under this arming.
            self.plans.plan = None
            self.gate.end('completed')
            self._ended_at(self.k)
            self._publish_state()

    def _ended_at(self, k: int) -> None:
        """Report an arming's end in the diagnostics: the counts and the driver's sample."""
        self.node_status['driver'] = dict(self.gate.counts)
        self.node_status['arming_ended_sample'] = k

    # ------------------------------------------------------------------ plans
    def _next_sample(self) -> int:
        """The next sample to execute: lockstep, the next one stepped; real time, the one
        after the last tick that has passed (the samples since the last packet have been
        executed under the plan in force then, even if not yet published)."""
        if self.lockstep or self._t0_steady_ns is None:
            return self.k
        elapsed = time.monotonic_ns() - self._t0_steady_ns
        return max(self.k, int(elapsed // self.dt_ns) + 1)

    def _on_plan(self, data: bytes) -> None:
        next_sample = self._next_sample()
        late = 0
        try:
            message = conversions.read_plan_cdr(data)
            plan = contract.plan_from_message(message, self.start_ns or 0, self.rate_hz)
        except ValueError as exc:
            first, reason = None, str(exc)
            self.plans.counts['refused'] += 1
        else:
            first = plan.first
            reason = self.gate.check(message[1], message[0], first)
            if reason is not None:
                self.plans.counts['refused'] += 1
            else:
                late, reason = self.plans.revise(plan, next_sample)
            if reason is None:
                starts = self.gate.state != EXECUTING
                self.gate.accepted(message[0])
                self._plan_end = self.plans.plan.end()
                self.tape.revised(max(first, next_sample))
                if starts and self.own('settle_on_arm'):
                    # The maneuver's sample 0: the gauge noise from the seed there, as offline
                    # and in lockstep (where it restarted at this very sample already), so
                    # that a real-time run and a lockstep run of one seed see one noise.
                    self.daq = self._seeded_daq()
                    self.tape.restart_noise(max(first, next_sample), self.daq)
        if reason is not None:
            self.log.error(f'torque plan refused: {reason}')
        elif late:
            self.log.warning(f'torque plan revision {late} samples late: applied '
                             f'from sample {next_sample} instead of {first}',
                             throttle_duration_sec=1.0)
        self.node_status['plan'] = dict(self.plans.counts)
        self.node_status['driver'] = dict(self.gate.counts)
        level = b'\x02' if reason else (b'\x01' if late else b'\x00')
        self._events_pub.publish(conversions.diagnostic_array(
            self._stamp(next_sample), 'driver/plan_events',
            {'first_sample': first, 'arrival_sample': next_sample, 'late_samples': late,
             'refused': reason}, level, reason or ('late' if late else 'accepted')))
        self._run_lockstep()

    def _on_arm(self, request, response):
        """Arm for one maneuver: the reply's message is JSON with the arming id (which every
        plan of the maneuver must carry in ``header.frame_id``), the next sample and its
        stamp, the encoder reading there and the driver's hard limits."""
        if self.gate.state != IDLE:
            response.success = False
            response.message = (f'the driver is {self.gate.state} (arming '
                                f'{self.gate.arming_id}); stop it or let its maneuver end '
                                'before arming again')
            self.gate.counts['arm_refused'] += 1
            self.node_status['driver'] = dict(self.gate.counts)
            self.log.warning(f'driver/arm refused: {response.message}')
            return response
        if self.lockstep:
            # Wait here for the new maneuver's plan (the last one may have said final further).
            self.final_k = self.k
        next_sample = self._next_sample()
        if self.own('settle_on_arm') and self._disturbed:
            next_sample = self._settle(next_sample)
        arming_id = self.gate.arm(next_sample, STEADY.now().nanoseconds / contract.NS_PER_S)
        counts = self.tape.peek().encoder_counts
        reply = {'arming_id': arming_id, 'mode': self.own('mode'),
                 'sample_rate_hz': self.rate_hz, 'next_sample': next_sample,
                 'next_sample_stamp_ns': (self._stamp(next_sample) if self.start_ns is not None
                                          else None),
                 'encoder_counts': counts, 'arm_timeout_s': self.own('arm_timeout_s'),
                 'limits': dataclasses.asdict(self.limits)}
        response.success, response.message = True, json.dumps(reply)
        self.node_status['driver'] = dict(self.gate.counts)
        self.node_status.pop('arming_ended_sample', None)
        self._publish_state()
        self.log.info(f'armed ({arming_id}) from sample {next_sample}')
        return response

    #: Simulation, ``settle_on_arm``: samples at rest before an arming's first sample, so
    #: that the sensor chain (spike guard, rate differentiator) has seen the settled beam.
    SETTLE_SAMPLES = 100

    def _settle(self, next_sample: int) -> int:
        """Simulation: the beam at rest from the next sample to compute on, the hub where it
        stands (on the count its encoder reads), :data:`SETTLE_SAMPLES` of rest and the
        gauge noise from the seed again (lockstep: exactly at the arming's first sample, as
        offline); the arming's first sample."""
        self.daq = self._seeded_daq()
        self.tape.settle(self.daq)
        if not self.lockstep:
            self._disturbed = False
            return next_sample + self.SETTLE_SAMPLES
        self.final_k = self.k + self.SETTLE_SAMPLES
        while self.k < self.final_k:
            self._run_lockstep()
        self.daq = self._seeded_daq()
        self.tape.settle(self.daq)
        self._disturbed = False
        return self.k

    def _seeded_daq(self) -> Daq:
        """A DAQ whose gauge noise starts from the seed."""
        return Daq(self.cfg.sensors, self.own('seed'))

    def _on_stop(self, request, response):
        next_sample = self._next_sample()
        was = self.gate.state
        self.plans.stop(next_sample)
        self.tape.revised(next_sample)
        self.gate.end('stopped')
        self.node_status['plan'] = dict(self.plans.counts)
        self._ended_at(next_sample)
        self._publish_state()
        response.success = True
        response.message = (f'torque zeroed from sample {next_sample} on; plan dropped; '
                            f'driver {was} -> idle')
        self.log.warning(response.message)
        return response

    def _check_expiry(self) -> None:
        if self.gate.expire(STEADY.now().nanoseconds / contract.NS_PER_S):
            self._ended_at(self.k)
            self.log.warning('arming expired: no plan within '
                             f'{self.own("arm_timeout_s"):g} s')
            self._publish_state()

    def _publish_state(self) -> None:
        """``driver/state``: the arming state, why the last arming ended, the counters."""
        gate = self.gate
        values = {'state': gate.state, 'arming_id': gate.arming_id, 'ended': gate.ended,
                  'hard_limit': self.hard_limit, 'driver': dict(gate.counts),
                  'plan': dict(self.plans.counts)}
        level = b'\x02' if gate.ended == 'hard_limit' else b'\x00'
        self._state_pub.publish(conversions.diagnostic_array(
            self._stamp(self.k) if self.start_ns is not None else 0, 'driver/state', values,
            level, gate.state + (f' (last arming: {gate.ended})' if gate.ended else '')))

    # ------------------------------------------------------------------ lockstep
    #: Lockstep: samples stepped per callback at most (the executor stays responsive).
    SLICE = 100

    def _on_final_until(self, data: bytes) -> None:
        try:
            stamp = conversions.read_time_cdr(data)
        except ValueError as exc:
            self.log.error(f'bad torque_plan/final_until ignored: {exc}',
                           throttle_duration_sec=1.0)
            return
        k = contract.sample_index(stamp, self.start_ns, self.rate_hz)
        if k > self.final_k:
            self.final_k = k
            self._run_lockstep()

    def _run_lockstep(self) -> None:
        if not self.lockstep:
            return
        end = min(self.final_k, self.k + self.SLICE)
        while self.k < end:
            self._step()
            if self.k % self._clock_every == 0:
                self._publish_clock()

    def _publish_clock(self) -> None:
        self._clock_pub.publish(Clock(clock=conversions.to_time(self._stamp(self.k))))

    def _idle_clock(self) -> None:
        if not self._stepped:
            self._publish_clock()
        self._stepped = False

    # ------------------------------------------------------------------ real time
    def _tick(self) -> None:
        now = time.monotonic_ns()
        if self._t0_steady_ns is None:
            # Sample 0's tick is this wake-up's scheduled time (the timer's next call less one
            # period) plus the lead, not the moment the callback got to run: the ticks then
            # fall on the timer's own schedule. (Anchored on a late first wake-up, every later
            # one came just before a tick and left that sample a packet late.)
            scheduled = now + (self._packet_timer.time_until_next_call() or 0) - self._packet_ns
            t0 = min(now, max(scheduled, now - self._packet_ns)) + self._lead_ns
            self._t0_steady_ns = t0
            self.start_ns = self.get_clock().now().nanoseconds + (t0 - now)
            if self.timing is not None:
                self.timing['start_ns'] = self.start_ns
                self.timing['t0_steady_ns'] = t0
        # The newest sample due by the end of the lead, published at its tick.
        newest = int((now + self._lead_ns - self._t0_steady_ns) // self.dt_ns)
        wait_ns = self._t0_steady_ns + newest * self.dt_ns - now
        if wait_ns > 0:
            time.sleep(wait_ns * 1e-9)
        due = newest + 1 - self.k
        if self._packet_newest is not None and due > 0:
            self._packet_newest.append(newest)
            self._packet_ready_ns.append(time.monotonic_ns())
        for _ in range(max(0, due)):
            self._step()
        self.tape.prefetch()


main = main_for(PlantSim)

if __name__ == '__main__':
    main()
