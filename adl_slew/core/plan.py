"""Time-stamped torque plans: what a controller commits and the driver executes on its clock.

A plan is piecewise-constant torque on the sample grid: ``(sample, torque)`` points, the
torque of each held until the next point; a *complete* plan ends at zero torque, so that the
slew finishes and the hub comes to rest if the controller says nothing more. A revision
replaces the plan from its first point on.

Controller side, :class:`Planner`: from a command generator's state it makes the complete
plan the generator would fly if it learnt nothing more (a copy of it run against the model,
noise free), and the revisions that keep the published plan equal to what the generator
commands. Every closed-loop decision of the generators changes the command no earlier than
``controller.plan_lead_s`` after the data it is based on, so a revision's first changed sample
is always that far ahead of the last measurement the controller used: it reaches the driver
in time whenever the transport is faster than the lead.

Driver side, :class:`PlanExecutor`: the torque of sample k is the plan's value at k. A
revision whose first point is at or before the next sample to execute is late: it applies
from the next sample on and its lateness (samples) is counted. A plan with a non-finite or
out-of-limit torque, samples that do not increase, or that does not end at zero is refused
whole. ``stop`` zeroes the torque at once and drops the plan.
"""
from __future__ import annotations

import bisect
import copy
import math
from dataclasses import dataclass

import numpy as np

from .plant import ModalModel, Plant
from .sensors import Measurement

#: Longest plan a planner makes [samples at 1 kHz: 60 s]; a generator that has not finished
#: by then gets a plan that ends in zero there (the maneuver times out anyway).
MAX_PLAN_SAMPLES = 60_000


@dataclass(frozen=True)
class TorquePlan:
    """Piecewise-constant torque from ``samples[0]`` on (see the module docstring).

    Attributes
    ----------
    samples : tuple of int
        Strictly increasing sample indices of the points (from the maneuver start).
    torque_n_m : tuple of float
        Torque from each point on [N m].
    """

    samples: tuple
    torque_n_m: tuple

    def __post_init__(self):
        object.__setattr__(self, 'samples', tuple(int(k) for k in self.samples))
        object.__setattr__(self, 'torque_n_m', tuple(float(t) for t in self.torque_n_m))
        if len(self.samples) != len(self.torque_n_m) or not self.samples:
            raise ValueError(f'plan: {len(self.samples)} samples for {len(self.torque_n_m)} '
                             'torques; a plan needs one torque per point and at least one')

    @classmethod
    def from_runs(cls, start: int, runs) -> 'TorquePlan':
        """A plan from ``(torque, n)`` runs starting at sample ``start`` (equal runs merged),
        ending at zero after the last run."""
        samples, torques = [], []
        k = start
        for torque, n in runs:
            if n <= 0:
                continue
            if not torques or torque != torques[-1]:
                samples.append(k)
                torques.append(float(torque))
            k += n
        if not torques or torques[-1] != 0.0:
            samples.append(k)
            torques.append(0.0)
        return cls(tuple(samples), tuple(torques))

    @property
    def first(self) -> int:
        """First sample the plan sets."""
        return self.samples[0]

    @property
    def complete(self) -> bool:
        """Whether the plan ends at zero torque."""
        return self.torque_n_m[-1] == 0.0

    def value_at(self, k: int) -> float:
        """Torque of sample k (before the first point: nan, the plan does not say)."""
        i = bisect.bisect_right(self.samples, k) - 1
        return math.nan if i < 0 else self.torque_n_m[i]

    def end(self) -> int:
        """Sample from which the torque is zero for good."""
        if not self.complete:
            return MAX_PLAN_SAMPLES
        i = len(self.torque_n_m) - 1
        while i > 0 and self.torque_n_m[i - 1] == 0.0:
            i -= 1
        return self.samples[i]

    def tail(self, k: int) -> 'TorquePlan':
        """The plan from sample k on (its value at k first)."""
        i = bisect.bisect_right(self.samples, k)
        head = self.value_at(k)
        samples = (k,) + tuple(self.samples[i:])
        torques = (head,) + tuple(self.torque_n_m[i:])
        return TorquePlan(samples, torques)

    def first_difference(self, other: 'TorquePlan', start: int) -> int | None:
        """The first sample >= ``start`` where ``other`` differs from this plan (None: none)."""
        points = sorted({start} | {k for k in self.samples + other.samples if k >= start})
        for k in points:
            a, b = self.value_at(k), other.value_at(k)
            if not (a == b or (math.isnan(a) and math.isnan(b))):
                return k
        return None

    def check(self, max_torque_n_m: float) -> None:
        """Refuse a plan the driver must not execute.

        Raises
        ------
        ValueError
            Naming the first bad point: a non-finite torque or one above ``max_torque_n_m``
            in magnitude, samples that do not increase, or a last torque that is not zero.
        """
        for i, (k, torque) in enumerate(zip(self.samples, self.torque_n_m)):
            if not math.isfinite(torque):
                raise ValueError(f'plan point {i} (sample {k}): torque = {torque!r} is not '
                                 'finite')
            if abs(torque) > max_torque_n_m:
                raise ValueError(f'plan point {i} (sample {k}): torque = {torque!r} N m is out '
                                 f'of range; allowed range [{-max_torque_n_m!r}, '
                                 f'{max_torque_n_m!r}] (the driver\'s torque limit)')
            if i and k <= self.samples[i - 1]:
                raise ValueError(f'plan point {i}: sample {k} does not follow sample '
                                 f'{self.samples[i - 1]}; the points must be in time order')
        if not self.complete:
            raise ValueError(f'plan ends at torque {self.torque_n_m[-1]!r} N m from sample '
                             f'{self.samples[-1]}; a plan must end at zero torque')


class PlanExecutor:
    """The driver's side: the plan in force and the record of its revisions.

    Parameters
    ----------
    max_torque_n_m : float
        The driver's own torque limit [N m]; a plan above it is refused.
    """

    def __init__(self, max_torque_n_m: float):
        self.max_torque_n_m = float(max_torque_n_m)
        self.plan: TorquePlan | None = None
        self.counts = {'revisions': 0, 'late': 0, 'late_samples': 0, 'refused': 0,
                       'stops': 0}
        #: One entry per revision received: (arrival sample, first sample, late samples,
        #: refusal reason or None).
        self.events: list[tuple] = []

    def revise(self, revision: TorquePlan, next_sample: int) -> tuple[int, str | None]:
        """Take a revision that arrived when ``next_sample`` is the next sample to execute.

        Returns
        -------
        tuple
            ``(late samples, refusal reason or None)``; a refused revision changes nothing.
        """
        try:
            revision.check(self.max_torque_n_m)
        except ValueError as exc:
            self.counts['refused'] += 1
            self.events.append((next_sample, revision.first, 0, str(exc)))
            return 0, str(exc)
        late = max(0, next_sample - revision.first)
        if late:
            self.counts['late'] += 1
            self.counts['late_samples'] += late
            revision = revision.tail(next_sample)
        if self.plan is None or revision.first <= self.plan.first:
            self.plan = revision
        else:
            keep = bisect.bisect_left(self.plan.samples, revision.first)
            self.plan = TorquePlan(self.plan.samples[:keep] + revision.samples,
                                   self.plan.torque_n_m[:keep] + revision.torque_n_m)
        self.counts['revisions'] += 1
        self.events.append((next_sample, revision.first + late if late else revision.first,
                            late, None))
        return late, None

    def stop(self, from_sample: int | None = None) -> None:
        """Zero the torque from ``from_sample`` on (default: drop the plan altogether)."""
        if from_sample is None or self.plan is None or from_sample <= self.plan.first:
            self.plan = None
        else:
            keep = bisect.bisect_left(self.plan.samples, from_sample)
            self.plan = TorquePlan(self.plan.samples[:keep] + (int(from_sample),),
                                   self.plan.torque_n_m[:keep] + (0.0,))
        self.counts['stops'] += 1

    def torque_at(self, k: int) -> float:
        """Torque of sample k: the plan's value, zero without a plan or before it."""
        if self.plan is None:
            return 0.0
        value = self.plan.value_at(k)
        return 0.0 if math.isnan(value) else value

    def runs(self, k: int, n: int) -> list[tuple[float, int]]:
        """The torque of samples k..k+n-1 as ``(torque, count)`` runs."""
        out = []
        end = k + n
        while k < end:
            torque = self.torque_at(k)
            nxt = end
            if self.plan is not None:
                later = [s for s in self.plan.samples if k < s < end]
                if later:
                    nxt = later[0]
            out.append((torque, nxt - k))
            k = nxt
        return out


class Planner:
    """The controller's side: the complete plan of a command generator, and its revisions.

    Parameters
    ----------
    model : ModalModel
        The model the generator assumes (its copy is flown against it).
    dt_s : float
        Sample period [s].
    """

    def __init__(self, model: ModalModel, plant_params, dt_s: float):
        # plant_params: the model's PlantParams (the copy is flown against the model).
        self.model = model
        self.plant_params = plant_params
        self.dt_s = dt_s
        self.published: TorquePlan | None = None
        #: (sample, decision key) of the generator copy when the plan was made.
        self._predicted: list[tuple[int, object]] = []
        self._made_at = -1
        self._own_key = None
        self.plans_made = 0
        self._off_command = False
        self._state_changed = False
        self.history: list[tuple[float, int]] = []  # executed (torque, n) runs from sample 0

    def executed(self, torque: float, n: int, commanded: float | None = None) -> None:
        """Note that ``n`` more samples were executed at ``torque``.

        ``commanded``: the generator's own torque for them; when the driver applied another
        one (a revision that reached it late) and when it applies the command again, the
        state the plans were flown from is no longer the one the plant is in, and the next
        :meth:`revision` makes a new plan from the true one.
        """
        if commanded is not None:
            off = torque != commanded
            if off != self._off_command:
                self._off_command = off
                self._state_changed = True
        if self.history and self.history[-1][0] == torque:
            self.history[-1] = (torque, self.history[-1][1] + n)
        else:
            self.history.append((torque, n))

    def _model_state(self) -> Plant:
        plant = Plant(self.plant_params, self.dt_s)
        for torque, n in self.history:
            plant.state = plant.trajectory(torque, n)[:, -1].copy()
        return plant

    def plan(self, ctrl, sample: int) -> TorquePlan:
        """The complete plan from ``sample`` of a copy of ``ctrl`` flown against the model.

        ``ctrl`` has observed every sample before ``sample``; the copy is fed the model's
        noise-free response from there, so its decisions are the ones the model predicts,
        and its commands before ``sample + lead`` are the generator's own.
        """
        shared = (self.model, getattr(ctrl, 'cfg', None))
        clone = copy.deepcopy(ctrl, {id(obj): obj for obj in shared})
        plant = self._model_state()
        runs = []
        # The key a generator shows from sample k on: decisions of `command_run` at sample j
        # show from j + 1, those of `observe` up to k - 1 from k (as the real one's).
        predicted = [(sample, _decision_key(clone))]
        k = sample
        while not clone.finished and k - sample < MAX_PLAN_SAMPLES:
            torque, n = clone.command_run(400)
            predicted.append((k + 1, _decision_key(clone)))
            states = plant.trajectory(torque, n)
            out = plant.outputs(states[:, :-1])
            used = clone.observe(Measurement(
                gauge_v=np.full(n, math.nan), root_moment_n_m=out.root_moment_n_m,
                hub_angle_rad=out.hub_angle_rad, hub_rate_rad_s=out.hub_rate_rad_s))
            plant.state = states[:, used].copy()
            runs.append((torque, used))
            k += used
            predicted.append((k, _decision_key(clone)))
        self._predicted = predicted
        self._made_at = sample
        self._state_changed = False
        self.plans_made += 1
        self._own_key = _decision_key(ctrl)
        return TorquePlan.from_runs(sample, runs)

    def diverged(self, ctrl, sample: int) -> bool:
        """Whether the generator's decisions now differ from what the last plan predicted."""
        expected = None
        for k, key in self._predicted:
            if k <= sample:
                expected = key
        return _decision_key(ctrl) != expected

    def revision(self, ctrl, sample: int, min_interval: int = 0,
                 follow_prediction: bool = True) -> TorquePlan | None:
        """The revision to publish after the generator observed samples up to ``sample - 1``
        (and was asked for its command of ``sample``), or None when the published plan holds.

        A new plan is made when the generator's decisions differ from the prediction, at most
        every ``min_interval`` samples unless the generator itself decided something new (a
        model that predicts a decision too early would otherwise replan at every sample; any
        change such a decision makes lies at least the lead ahead, so a replan within the
        lead is in time). With ``follow_prediction`` false (a controller that is behind the
        driver, whose revisions would be late anyway) only the generator's own decisions make
        a new plan: replanning on every divergence would only put it further behind.
        """
        if self.published is None:
            self.published = self.plan(ctrl, sample)
            return self.published
        own = _decision_key(ctrl) != self._own_key or self._state_changed
        if not own and (not follow_prediction or not self.diverged(ctrl, sample)
                        or sample - self._made_at < min_interval):
            return None
        new = self.plan(ctrl, sample)
        first = self.published.first_difference(new, sample)
        self.published = _merge(self.published, new, sample)
        return None if first is None else new.tail(first)


def _merge(old: TorquePlan, new: TorquePlan, sample: int) -> TorquePlan:
    keep = int(np.searchsorted(old.samples, sample, side='left'))
    return TorquePlan(old.samples[:keep] + new.samples, old.torque_n_m[:keep] + new.torque_n_m)


def _decision_key(ctrl) -> object:
    """What a generator has decided (its future command), for comparing two of them."""
    key = getattr(ctrl, 'decision_key', None)
    return key() if key is not None else None
