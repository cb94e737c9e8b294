"""Fault injection into a sample stream, ROS-free (numpy only).

:class:`FaultInjector`: seeded, deterministic corruption of a sample stream (drop, NaN,
spike, extra noise, a frozen reading), as a flaky DAQ or network would produce it. The draws
are made once per sample in sample order, so a run is repeatable for a seed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from .params import Rule, check_rules

#: What :meth:`FaultInjector.sample` returns for a sample.
KEEP, DROP, NAN, SPIKE, FROZEN = 'keep', 'drop', 'nan', 'spike', 'frozen'


@dataclass(frozen=True)
class FaultParams:
    """Faults injected into one sample stream (all off by default).

    Parameters
    ----------
    drop_ratio : float
        Probability that a sample is not published (real time only) [-].
    nan_ratio : float
        Probability that the moment of a sample is NaN [-].
    spike_ratio : float
        Probability that the moment of a sample has a spike of ``spike_n_m`` [-].
    spike_n_m : float
        Spike height (random sign), as root moment [N m].
    noise_n_m : float
        Extra white noise on the moment, standard deviation [N m].
    freeze_start_s : float
        The moment freezes (the last value is repeated) this long after the stream's first
        active sample (the first torque command); negative: never [s].
    freeze_duration_s : float
        How long the moment stays frozen [s].
    seed : int
        Seed of the draws [-].
    """

    drop_ratio: float = 0.0
    nan_ratio: float = 0.0
    spike_ratio: float = 0.0
    spike_n_m: float = 0.05
    noise_n_m: float = 0.0
    freeze_start_s: float = -1.0
    freeze_duration_s: float = 0.0
    seed: int = 0

    #: Allowed value of each field; the node parameters are ``fault_<field>``.
    RULES: ClassVar[dict] = {
        'drop_ratio': Rule.range(0.0, 1.0), 'nan_ratio': Rule.range(0.0, 1.0),
        'spike_ratio': Rule.range(0.0, 1.0), 'spike_n_m': Rule.range(0.0, 1e6),
        'noise_n_m': Rule.range(0.0, 1e6), 'freeze_start_s': Rule.range(-1.0, 3600.0),
        'freeze_duration_s': Rule.range(0.0, 3600.0), 'seed': Rule.range(0, 2 ** 63 - 1),
    }

    def __post_init__(self):
        check_rules(self, 'fault', separator='_')
        if self.drop_ratio + self.nan_ratio + self.spike_ratio > 1.0:
            raise ValueError('fault_drop_ratio + fault_nan_ratio + fault_spike_ratio = '
                             f'{self.drop_ratio + self.nan_ratio + self.spike_ratio!r} is out '
                             'of range; allowed range [0.0, 1.0]')

    @property
    def active(self) -> bool:
        """Whether any fault is injected."""
        return (self.drop_ratio > 0.0 or self.nan_ratio > 0.0 or self.spike_ratio > 0.0
                or self.noise_n_m > 0.0 or (self.freeze_start_s >= 0.0
                                            and self.freeze_duration_s > 0.0))


class FaultInjector:
    """Seeded corruption of a scalar sample stream (see :class:`FaultParams`).

    Parameters
    ----------
    params : FaultParams
        The faults.
    dt_s : float
        Sample period [s] (for the freeze window).
    """

    def __init__(self, params: FaultParams, dt_s: float):
        self.params = params
        self.dt_s = dt_s
        self._rng = np.random.default_rng(params.seed)
        self.counts = {DROP: 0, NAN: 0, SPIKE: 0, FROZEN: 0}
        self._k = 0
        self._frozen = None
        p = params
        self._freeze = ((int(round(p.freeze_start_s / dt_s)),
                         int(round((p.freeze_start_s + p.freeze_duration_s) / dt_s)))
                        if p.freeze_start_s >= 0.0 and p.freeze_duration_s > 0.0 else None)

    def sample(self, value: float) -> tuple[str, float]:
        """(what happened, the value to publish) for the next sample of the stream.

        Exactly two uniform and one normal draw per sample, whatever happens, so that the
        faults of later samples do not depend on those of earlier ones.
        """
        p = self.params
        u, sign = self._rng.random(2)
        noise = float(self._rng.standard_normal()) * p.noise_n_m
        k, self._k = self._k, self._k + 1
        if self._freeze is not None and self._freeze[0] <= k < self._freeze[1]:
            if self._frozen is None:
                self._frozen = value
            self.counts[FROZEN] += 1
            return FROZEN, self._frozen
        self._frozen = None
        value = value + noise
        if u < p.drop_ratio:
            self.counts[DROP] += 1
            return DROP, value
        if u < p.drop_ratio + p.nan_ratio:
            self.counts[NAN] += 1
            return NAN, math.nan
        if u < p.drop_ratio + p.nan_ratio + p.spike_ratio:
            self.counts[SPIKE] += 1
            return SPIKE, value + (p.spike_n_m if sign < 0.5 else -p.spike_n_m)
        return KEEP, value
