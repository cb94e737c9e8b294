"""The simulated driver's samples: the plant and the DAQ under an executed torque plan.

The plan says the torque of every sample ahead of the driver's clock, so the plant need not
be stepped one sample at a time: :class:`PlanTape` computes the samples ahead in blocks, each
constant-torque run of the plan with one closed-form :meth:`Plant.trajectory` call (what the
offline simulation does), and the driver reads them out one per tick. A revision of the plan
from sample f on cuts the tape at f: the plant's state there is kept with the block, the
noise stream is rewound to f, and the samples from f on are computed again under the new
plan. A sample costs a few microseconds instead of two numpy round trips on one-element
arrays, and the result is the same physics (to rounding) as stepping sample by sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .plan import PlanExecutor
from .plant import Plant
from .sensors import Daq

#: Samples computed ahead per block (at most; a block also ends where the plan switches).
BLOCK_SAMPLES = 50


@dataclass(frozen=True)
class DriverSample:
    """One sample as the driver executes it.

    Attributes
    ----------
    k : int
        Sample index.
    torque_n_m : float
        Torque applied over the sample (the plan's, saturated) [N m].
    hub_angle_rad, hub_rate_rad_s, root_moment_n_m : float
        The true state at the sample's start [rad, rad/s, N m].
    encoder_counts : int
        The encoder reading [counts].
    gauge_v : float
        The bridge voltage at the ADC output [V].
    """

    k: int
    torque_n_m: float
    hub_angle_rad: float
    hub_rate_rad_s: float
    root_moment_n_m: float
    encoder_counts: int
    gauge_v: float


class PlanTape:
    """Samples of the plant and DAQ under ``plans``, computed ahead in blocks.

    Parameters
    ----------
    plant : Plant
        The plant; its state is the state after the last computed sample.
    daq : Daq
        The DAQ; its noise stream is positioned after the last computed sample.
    plans : PlanExecutor
        The plan in force (read when a block is computed).
    block_samples : int
        Samples per block at most.
    """

    def __init__(self, plant: Plant, daq: Daq, plans: PlanExecutor,
                 block_samples: int = BLOCK_SAMPLES):
        if block_samples < 1:
            raise ValueError(f'block_samples = {block_samples!r} is not allowed; use an '
                             'integer in [1, inf)')
        self.plant = plant
        self.daq = daq
        self.plans = plans
        self.block_samples = int(block_samples)
        #: Next sample to read.
        self.k = 0
        self._start = 0           # sample of the block's first row
        self._rows: list = []     # per sample: (torque, angle, rate, moment, counts, gauge_v)
        self._states = None       # states at the start of each row, shape (2, n, modes)
        self._noise_state = None  # the DAQ's noise stream at the block's start
        self._restart = None      # (sample, Daq): a noise stream to start there

    def next(self) -> DriverSample:
        """The next sample (computing a block when the tape has run out)."""
        sample = self.peek()
        self.k += 1
        return sample

    def peek(self) -> DriverSample:
        """The next sample, without reading it."""
        self.prefetch()
        return DriverSample(self.k, *self._rows[self.k - self._start])

    def prefetch(self) -> None:
        """Compute the next block now if the tape has run out (what the next :meth:`next`
        would do), so that a real-time driver computes between its ticks, not on them. A
        revision before the next read cuts the block as usual."""
        if self.k - self._start >= len(self._rows):
            self._compute(self.k)

    def settle(self, daq: Daq) -> None:
        """Simulation: from the next sample on, the beam at rest, the hub at rest where it
        stands (on the encoder count it reads there, so the reading is exact) and ``daq``'s
        noise stream; what was computed ahead is dropped."""
        self.revised(self.k)
        self._rows, self._start, self._states = [], self.k, None
        self.daq, self._restart = daq, None
        model = self.plant.model
        angle = float(self.plant.state[0] @ model.angle_gain)
        counts = round(angle * self.daq.counts_per_rad)
        state = np.zeros_like(self.plant.state)
        state[0, 0] = counts / self.daq.counts_per_rad / model.angle_gain[0]
        self.plant.state = state

    def restart_noise(self, first: int, daq: Daq) -> None:
        """Simulation: ``daq``'s noise stream from sample ``first`` on (from the next sample
        to read if ``first`` has been read); the samples before it keep theirs, and the
        plant is not touched (what was computed from there is computed again the same way).
        """
        first = max(int(first), self.k)
        self.revised(first)
        # Taken up by the block that starts there (no block spans it): a revision before it
        # still rewinds the stream the samples before it were drawn from.
        self._restart = (first, daq)

    def revised(self, first: int) -> None:
        """The plan changed from sample ``first`` on: forget what was computed from there.

        ``first`` before the next sample to read is taken as the next sample (what is read
        has been executed).
        """
        cut = max(int(first), self.k) - self._start
        if cut >= len(self._rows):
            return
        self.plant.state = self._states[:, cut].copy()
        self.daq.rewind(self._noise_state, cut)
        self._rows = self._rows[:cut]
        self._states = self._states[:, :cut]

    def _compute(self, k: int) -> None:
        plant = self.plant
        block = self.block_samples
        if self._restart is not None and self._restart[0] <= k:
            self.daq, self._restart = self._restart[1], None
        elif self._restart is not None:
            block = min(block, self._restart[0] - k)  # up to the noise's restart
        self._noise_state = self.daq.noise_state()
        states, torques = [], []
        for torque, n in self.plans.runs(k, block):
            applied = plant.saturate(torque)
            trajectory = plant.trajectory(applied, n)
            states.append(trajectory[:, :-1])
            plant.state = trajectory[:, -1].copy()
            torques.extend([applied] * n)
        block = np.concatenate(states, axis=1)
        out = plant.outputs(block)
        raw = self.daq.sample(out.root_moment_n_m, out.hub_angle_rad)
        self._start = k
        self._states = block
        self._rows = list(zip(torques, out.hub_angle_rad.tolist(), out.hub_rate_rad_s.tolist(),
                              out.root_moment_n_m.tolist(), raw.encoder_counts.tolist(),
                              raw.gauge_v.tolist()))


# ----------------------------------------------------------------------------- arming
#: Driver states (:class:`ArmingGate`).
IDLE, ARMED, EXECUTING = 'idle', 'armed', 'executing'


@dataclass(frozen=True)
class DriverLimits:
    """The driver's own hard limits, enforced whatever it is sent.

    Attributes
    ----------
    max_torque_n_m : float
        A plan with a larger torque magnitude is refused whole [N m].
    hub_angle_min_rad, hub_angle_max_rad : float
        Hub angle envelope: a sample outside it turns the torque off [rad].
    hub_rate_max_rad_s : float
        A sample with a larger hub rate magnitude turns the torque off [rad/s].
    root_moment_max_n_m : float
        The structure's allowable root moment as the rig states it: a controller whose own
        allowable level is above it is refused at arming (checked by the controller from the
        arm reply) [N m].
    """

    max_torque_n_m: float
    hub_angle_min_rad: float
    hub_angle_max_rad: float
    hub_rate_max_rad_s: float
    root_moment_max_n_m: float

    def __post_init__(self):
        for name in ('max_torque_n_m', 'hub_rate_max_rad_s', 'root_moment_max_n_m'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} = {value!r} is not allowed; allowed range (0, inf)')
        if not (math.isfinite(self.hub_angle_min_rad) and math.isfinite(self.hub_angle_max_rad)
                and self.hub_angle_min_rad < self.hub_angle_max_rad):
            raise ValueError(f'hub_angle_min_rad = {self.hub_angle_min_rad!r}, '
                             f'hub_angle_max_rad = {self.hub_angle_max_rad!r} are not allowed; '
                             'both finite, min < max')

    def violation(self, hub_angle_rad: float, hub_rate_rad_s: float) -> str | None:
        """What a sample's state breaks (None: nothing)."""
        if not self.hub_angle_min_rad <= hub_angle_rad <= self.hub_angle_max_rad:
            return (f'hub angle {hub_angle_rad:.6g} rad outside the envelope '
                    f'[{self.hub_angle_min_rad:g}, {self.hub_angle_max_rad:g}] rad')
        if not abs(hub_rate_rad_s) <= self.hub_rate_max_rad_s:
            return (f'hub rate {hub_rate_rad_s:.6g} rad/s beyond '
                    f'+/- {self.hub_rate_max_rad_s:g} rad/s')
        return None


class ArmingGate:
    """Which plans the driver executes: only those of the current arming, while it lasts.

    ``idle`` -> :meth:`arm` (a new random arming id, the next sample) -> ``armed`` -> the
    first accepted plan -> ``executing`` -> the plan's end executed, :meth:`end` (a stop, a
    hard-limit trip) or, armed without a plan for ``arm_timeout_s``, expiry -> ``idle``. A
    plan is accepted only while armed or executing, carrying the arming's id, with the origin
    of the arming's first plan and no point before the arming's first sample; anything else
    is refused with the reason and counted. An id is never issued twice, so plans of an
    ended arming (a controller that goes on after a stop, a replayed bag) stay refused.

    Parameters
    ----------
    arm_timeout_s : float
        Armed without a plan for this long (on the caller's clock) ends the arming [s].
    token : callable, optional
        Makes a new arming id (default: 16 random hex digits from ``secrets``).
    """

    def __init__(self, arm_timeout_s: float, token=None):
        import secrets
        self.arm_timeout_s = float(arm_timeout_s)
        self._token = token or (lambda: secrets.token_hex(8))
        self.state = IDLE
        self.arming_id: str | None = None
        self.first_sample = 0
        self.origin_ns: int | None = None
        self.armed_at_s = 0.0
        #: Why the last arming ended (``completed``, ``stopped``, ``expired``, a limit).
        self.ended: str | None = None
        self.issued: set = set()
        self.counts = {'armings': 0, 'arm_refused': 0, 'completed': 0, 'stopped': 0,
                       'expired': 0, 'limit_trips': 0, 'not_armed': 0, 'foreign': 0}

    def arm(self, next_sample: int, now_s: float) -> str:
        """A new arming from ``next_sample`` on; its id.

        Raises
        ------
        RuntimeError
            If an arming is in force (naming its state).
        """
        if self.state != IDLE:
            self.counts['arm_refused'] += 1
            raise RuntimeError(f'the driver is {self.state} (arming {self.arming_id}); stop '
                               'it or let its maneuver end before arming again')
        token = self._token()
        while token in self.issued:
            token = self._token()
        self.issued.add(token)
        self.state, self.arming_id, self.origin_ns = ARMED, token, None
        self.first_sample, self.armed_at_s, self.ended = int(next_sample), float(now_s), None
        self.counts['armings'] += 1
        return token

    def check(self, arming_id: str, origin_ns: int, first_sample: int) -> str | None:
        """The reason a plan must be refused (None: it may be executed)."""
        if self.state == IDLE:
            self.counts['not_armed'] += 1
            ended = f' (the last arming ended: {self.ended})' if self.ended else ''
            return f'the driver is not armed{ended}; plans are executed only after driver/arm'
        if arming_id != self.arming_id:
            self.counts['foreign'] += 1
            return (f'arming id {arming_id!r} is not the armed one: plans are taken only '
                    'from the controller that armed the driver')
        if self.origin_ns is not None and origin_ns != self.origin_ns:
            self.counts['foreign'] += 1
            return (f'plan origin {origin_ns} ns differs from this arming\'s '
                    f'{self.origin_ns} ns')
        if first_sample < self.first_sample and self.origin_ns is None:
            self.counts['foreign'] += 1
            return (f'plan starts at sample {first_sample}, before the arming\'s first '
                    f'sample {self.first_sample}')
        return None

    def accepted(self, origin_ns: int) -> None:
        """A plan of this arming was accepted."""
        self.origin_ns = int(origin_ns)
        self.state = EXECUTING

    def end(self, why: str) -> None:
        """End the arming (``completed``, ``stopped``, ``expired`` or a hard limit)."""
        if self.state == IDLE:
            return
        self.counts[why if why in self.counts else 'limit_trips'] += 1  # else: a hard limit
        self.state, self.ended = IDLE, why

    def expire(self, now_s: float) -> bool:
        """End an arming that has waited too long for its first plan; whether it did."""
        if self.state == ARMED and now_s - self.armed_at_s > self.arm_timeout_s:
            self.end('expired')
            return True
        return False
