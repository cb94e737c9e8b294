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

    def next(self) -> DriverSample:
        """The next sample (computing a block when the tape has run out)."""
        i = self.k - self._start
        if i >= len(self._rows):
            self._compute(self.k)
            i = 0
        row = self._rows[i]
        sample = DriverSample(self.k, *row)
        self.k += 1
        return sample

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
        self._noise_state = self.daq.noise_state()
        states, torques = [], []
        for torque, n in self.plans.runs(k, self.block_samples):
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
