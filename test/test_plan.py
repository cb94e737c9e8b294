"""Torque plans (core.plan): the plan type, the driver's executor, and the planning session
flown against the plant with a transport delay, sample by sample, as the graph does."""
import dataclasses
import math

import numpy as np
import pytest

from adl_slew.core.controllers import AdlController
from adl_slew.core.maneuver import PlanningSession
from adl_slew.core.params import load_config
from adl_slew.core.plan import PlanExecutor, TorquePlan
from adl_slew.core.plant import Plant
from adl_slew.core.sensors import SensorChain
from adl_slew.core.simulate import simulate

CFG = load_config()


def test_plan_values_tail_and_difference():
    plan = TorquePlan((0, 10, 20), (0.15, -0.05, 0.0))
    assert math.isnan(plan.value_at(-1))
    assert [plan.value_at(k) for k in (0, 9, 10, 19, 20, 99)] == [0.15, 0.15, -0.05, -0.05,
                                                                  0.0, 0.0]
    assert plan.complete and plan.end() == 20
    assert plan.tail(15) == TorquePlan((15, 20), (-0.05, 0.0))
    other = TorquePlan((0, 12, 20), (0.15, -0.05, 0.0))
    assert plan.first_difference(other, 0) == 10
    assert plan.first_difference(other, 12) is None
    assert TorquePlan.from_runs(5, [(0.1, 3), (0.1, 2), (0.0, 4)]) == TorquePlan((5, 10),
                                                                                 (0.1, 0.0))
    assert TorquePlan.from_runs(0, [(0.1, 3)]).samples == (0, 3)


@pytest.mark.parametrize('plan, match', [
    (TorquePlan((0, 5), (math.nan, 0.0)), 'not finite'),
    (TorquePlan((0, 5), (math.inf, 0.0)), 'not finite'),
    (TorquePlan((0, 5), (0.2, 0.0)), r'out of range; allowed range \[-0.15, 0.15\]'),
    (TorquePlan((0, 5), (0.1, 0.05)), 'must end at zero'),
    (TorquePlan((5, 5), (0.1, 0.0)), 'time order'),
])
def test_the_driver_refuses_a_bad_plan_whole_and_names_it(plan, match):
    executor = PlanExecutor(0.15)
    executor.revise(TorquePlan((0, 100), (0.1, 0.0)), 0)
    late, reason = executor.revise(plan, 3)
    assert reason is not None and __import__('re').search(match, reason)
    assert executor.counts['refused'] == 1
    assert executor.torque_at(50) == 0.1  # the plan in force is unchanged


def test_a_late_revision_applies_from_the_next_sample_and_is_counted():
    executor = PlanExecutor(0.15)
    executor.revise(TorquePlan((0, 100), (0.1, 0.0)), 0)
    late, reason = executor.revise(TorquePlan((40, 60), (-0.1, 0.0)), 45)
    assert (late, reason) == (5, None)
    assert executor.torque_at(44) == 0.1 and executor.torque_at(45) == -0.1
    assert executor.torque_at(60) == 0.0
    assert executor.counts['late'] == 1 and executor.counts['late_samples'] == 5
    executor.stop()
    assert executor.torque_at(46) == 0.0 and executor.counts['stops'] == 1


def fly(cfg, controller, delay_samples, seed=0, plant=None, applied=False, kill_at=None,
        lag_samples=0, clock=True):
    """The graph in one process: the driver executes the plans, the controller sees each
    measurement and its revisions reach the driver `delay_samples` later. ``applied``: the
    controller is told the torque the driver applied (as the measurements carry it);
    ``kill_at``: the controller dies at that sample, the driver runs its last plan out;
    ``lag_samples``: the controller sees each measurement that many samples late (a
    controller behind the driver), told the driver's clock unless ``clock`` is false."""
    dt = cfg.maneuver.dt_s
    session = PlanningSession(cfg, controller)
    executor = PlanExecutor(cfg.plant.max_torque_n_m)
    sim = Plant(plant or cfg.plant, dt)
    sensors = SensorChain(cfg.sensors, dt, seed)
    executor.revise(session.first_plan(), 0)
    in_flight, seen = [], []
    torques, moments, measured = [], [], []
    k = 0
    while not session.done and k < 20_000:
        for item in [i for i in in_flight if i[0] <= k]:
            executor.revise(item[1], k)
            in_flight.remove(item)
        torque = executor.torque_at(k)
        states = sim.trajectory(torque, 1)
        out = sim.outputs(states[:, :-1])
        sim.state = states[:, 1].copy()
        meas = sensors.measure(out.root_moment_n_m, out.hub_angle_rad)
        torques.append(torque)
        moments.append(float(out.root_moment_n_m[0]))
        measured.append(float(meas.root_moment_n_m[0]))
        seen.append((meas, torque))
        if kill_at is not None and k >= kill_at:
            if not executor.torque_at(k) and k >= executor.plan.end():
                break
            k += 1
            continue
        while not session.done and session.k_observed <= k - lag_samples:
            for _ in session.due_windows(session.k_observed):
                session.apply(session.schedule.run(cfg.estimator.name, torques,
                                                   measured).estimate)
            meas_j, torque_j = seen[session.k_observed]
            revision = session.step(meas_j, applied_torque_n_m=torque_j if applied else None,
                                    clock_sample=k + 1 if clock and lag_samples else None)
            if revision is not None:
                in_flight.append((k + 1 + delay_samples, revision))
        k += 1
    return np.array(torques), np.array(moments), session, executor


def test_plans_are_flown_from_the_torque_the_driver_applied(lead_cfg):
    """Revisions 60 samples late (six times the 10-sample lead), the controller killed in
    the coast: its last plan, flown from the torque the driver really applied (and remade
    when the driver's torque left the command and came back), ends the slew nearer theta_f
    than one flown from its own commands. Not at it: the last revision was made before the
    controller could see how late it would be applied."""
    errors = {}
    for applied in (True, False):
        _, _, session, executor = fly(lead_cfg, 'adl', 60, seed=3, applied=applied,
                                      kill_at=1300)
        assert executor.counts['late'] > 0
        angle = _final_angle(lead_cfg, executor)
        errors[applied] = abs(angle - lead_cfg.maneuver.slew_angle_rad)
    assert errors[True] < 0.7 * errors[False], errors


def _final_angle(cfg, executor) -> float:
    """Hub angle at rest after the executor's plan, flown from rest on the model."""
    sim = Plant(cfg.plant, cfg.maneuver.dt_s)
    end = executor.plan.end()
    for torque, n in executor.runs(0, end + 3000):
        sim.state = sim.trajectory(torque, n)[:, -1].copy()
    return float(sim.outputs(sim.state[:, None]).hub_angle_rad[0])


@pytest.fixture(scope='module')
def lead_cfg():
    ctl = dataclasses.replace(CFG.controller, plan_lead_s=0.01, estimate_latency_s=0.01,
                              t4_lead_s=0.01, trigger_fraction=0.25)
    return dataclasses.replace(CFG, controller=ctl)


def test_a_longer_t4_lead_carries_the_t4_revision_through_a_longer_transport(lead_cfg):
    # With every decision 10 samples ahead, 25 samples of transport make revisions late
    # (the test below); with t4 decided 50 samples ahead, none is, and the run is the
    # simulation's (offline models the same t4 lead).
    ctl = dataclasses.replace(lead_cfg.controller, t4_lead_s=0.05)
    cfg = dataclasses.replace(lead_cfg, controller=ctl)
    reference = simulate(cfg, 'adl', seed=3, max_chunk_samples=400)
    torque, _, _, executor = fly(cfg, 'adl', 25, seed=3)
    assert executor.counts['late'] == 0 and executor.counts['revisions'] >= 2
    np.testing.assert_array_equal(torque, reference.torque_n_m)


@pytest.mark.parametrize('controller', ['bang_bang', 'zv', 'dl', 'adl'])
def test_plans_in_time_fly_exactly_the_simulation(lead_cfg, controller):
    reference = simulate(lead_cfg, controller, seed=3, max_chunk_samples=400)
    for delay in (0, 4, 10):
        torque, moment, session, executor = fly(lead_cfg, controller, delay, seed=3)
        assert executor.counts['late'] == 0 and executor.counts['refused'] == 0
        np.testing.assert_array_equal(torque, reference.torque_n_m)
        # The plant propagated per sample instead of per run: equal to rounding.
        np.testing.assert_allclose(moment, reference.root_moment_n_m, rtol=0, atol=1e-13)
        assert session.status().switch_times_s == reference.status.switch_times_s
    if controller != 'adl':
        assert executor.counts['revisions'] == 1  # open loop: the first plan is the whole one
    else:
        assert executor.counts['revisions'] >= 2


def test_after_a_late_t2_the_hold_is_re_timed_for_the_coast_the_driver_executed(monkeypatch):
    """EI x0.6, the controller 35 samples behind the driver (a busy core), revisions 3
    samples in transit: the t2 commit reaches the driver 20 samples late, which applies it
    from its arrival. Told the torque the driver applied, the generator re-times its hold
    for the first coast that really happened (``first_half_retimed``): max 0.97x (the hold
    then corrected to its target, 0.93x, for the gain identified in it), the hub at rest
    1.8 mrad from theta_f. Left with the hold designed for its own t2, the same run exceeds
    the allowable moment (1.06x) and stops 58 mrad short."""
    allowable = CFG.controller.allowable_root_moment_n_m
    plant = CFG.plant.with_changes(ei_scale=0.6)
    dt = CFG.maneuver.dt_s
    torque, moment, session, executor = fly(CFG, 'adl', 2, seed=1, plant=plant,
                                            lag_samples=35, applied=True)
    assert executor.counts['late'] == 1 and executor.counts['late_samples'] > 10
    assert 'first_half_retimed' in session.status().flags
    assert np.max(np.abs(moment)) < allowable
    end = int(round(session.status().end_time_s / dt))
    assert torque[-1] == 0.0 and np.max(np.abs(moment[end:])) < 0.05 * allowable
    # The second half mirrors the executed first half: the hub comes to rest at theta_f.
    true_cfg = dataclasses.replace(CFG, plant=plant)
    theta_f = CFG.maneuver.slew_angle_rad
    assert abs(_final_angle(true_cfg, executor) - theta_f) < 0.005
    monkeypatch.setattr(AdlController, 'adopt_executed', lambda self, steps, k: None)
    _, moment, session, executor = fly(CFG, 'adl', 2, seed=1, plant=plant, lag_samples=35,
                                       applied=True)
    assert np.max(np.abs(moment)) > allowable
    assert 'first_half_retimed' not in session.status().flags
    assert abs(_final_angle(true_cfg, executor) - theta_f) > 0.02


def test_revisions_later_than_the_lead_are_counted_and_still_finish_the_slew(lead_cfg):
    torque, moment, session, executor = fly(lead_cfg, 'adl', 25, seed=3)
    assert executor.counts['late'] > 0 and executor.counts['late_samples'] > 0
    assert torque[-1] == 0.0 and session.ctrl.finished


def test_a_dead_controller_leaves_a_plan_that_finishes_the_slew(lead_cfg):
    """Only the first plan (the model's contingency) reaches the driver: the hub still comes
    to rest near theta_f, with the torque at zero from the plan's end."""
    session = PlanningSession(lead_cfg, 'adl')
    plan = session.first_plan()
    sim = Plant(lead_cfg.plant, lead_cfg.maneuver.dt_s)
    executor = PlanExecutor(0.15)
    executor.revise(plan, 0)
    end = plan.end()
    for torque, n in executor.runs(0, end + 3000):
        sim.state = sim.trajectory(torque, n)[:, -1].copy()
    angle = float(sim.outputs(sim.state[:, None]).hub_angle_rad[0])
    assert abs(angle - lead_cfg.maneuver.slew_angle_rad) < 0.05
    assert executor.torque_at(end) == 0.0
